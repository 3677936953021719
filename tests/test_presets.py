"""preset=paper pinned to the paper's appendix table and TD3's own constants, as literals.

The paper (appendix "Hyperparameters"): learning rate actor 3e-4, critic 3e-3, batch size 100,
memory size 3e5, gamma 0.99, polyak update 0.995 (the kept fraction: tau = 0.005 in SB3's
convention, target <- (1 - tau) target + tau online), 7e4 steps before training, train
frequency and gradient steps 100, hidden layers [400, 300] for actor and critic; its baseline is
SB3's TD3, whose own constants are policy delay 2, target noise 0.2 clipped at 0.5, exploration
noise 0.1 and PyTorch's nn.Linear initialisation; AutoExpectRL: arms {0.2, 0.3, 0.4, 0.5},
bandit step size 0.2. The robust protocol (M2TD3's): a 10-point grid per dimension, 30
episodes per point. The numbers below are typed from those sources, not read from the code.
"""

from expectjax import config as config_lib

PAPER = dict(
    actor_lr=3e-4, critic_lr=3e-3, batch_size=100, buffer_size=300_000, gamma=0.99, tau=0.005,
    learning_starts=70_000, train_freq=100, gradient_steps=100, hidden=[400, 300],
    policy_delay=2, target_noise=0.2, target_noise_clip=0.5, expl_noise=0.1, init="torch",
    arms=[0.2, 0.3, 0.4, 0.5], eta=0.2, bandit="paper", num_envs=1, eval_grid=10, eval_episodes=30,
)


def test_preset_paper_is_the_papers_table():
    c = config_lib.make(env="hopper", preset="paper")
    got = {k: getattr(c, k) for k in PAPER}
    assert got == PAPER
    assert config_lib.make(env="hopper") == c  # paper is the TD3 family's default preset
    assert c.preset == "paper"


def test_polyak_reading():
    """The table's 0.995 is the fraction of the target kept: tau = 1 - 0.995."""
    assert abs(config_lib.make(env="hopper").tau - (1 - 0.995)) < 1e-12


def test_other_presets_do_not_leak_into_paper():
    smoke = config_lib.make(env="hopper", preset="smoke")
    assert (smoke.hidden, smoke.init) == ([64, 64], "flax")
    assert config_lib.make(env="hopper", preset="paper").hidden == [400, 300]


# The M2TD3 reference (its public repository's configs/algorithm/m2td3.yaml and
# configs/default.yaml), typed from there: batch 100, Adam lr 3e-4 for policy, critic and omega-hat, 1e5
# start steps, replay 1e6, gamma 0.99, tau 5e-3, policy_freq 2, exploration noise 0.1 a_max,
# target action noise 0.2 a_max clipped at 0.5 a_max, omega target noise sigma 0.1 D clipped at
# 0.25 D (0.2 and 0.5 of D / 2 here), omega exploration sigma D / 2, N = 5, L1 distance 0.1,
# p_min 0.05, both restart rules, 2 x 256 hidden layers, PyTorch initialisation, one env, and
# the quirks kept (time-outs terminal, one initial state per run, unclipped actions, no sigma
# decay, one exploration-noise scalar per step, the raw action into the critic). Updates run in blocks of train_freq = gradient_steps = 100 (the same update-to-data
# ratio as the reference's one step per env step; docs/methods.md says so).
M2TD3 = dict(
    batch_size=100, actor_lr=3e-4, critic_lr=3e-4, m2td3_omega_lr=3e-4, learning_starts=100_000,
    buffer_size=1_000_000, gamma=0.99, tau=0.005, policy_delay=2, expl_noise=0.1, target_noise=0.2,
    target_noise_clip=0.5, m2td3_omega_target_noise=0.2, m2td3_omega_target_clip=0.5, m2td3_expl_noise="shared",
    m2td3_critic_action="raw",
    m2td3_omega_std=1.0, m2td3_omega_hats=5, m2td3_distance=0.1, m2td3_p_min=0.05,
    m2td3_restart_distance=True, m2td3_restart_probability=True, hidden=[256, 256], init="torch",
    num_envs=1, m2td3_timeouts_terminal=True, m2td3_fixed_reset=True, m2td3_clip_actions=False,
    train_freq=100, gradient_steps=100, eval_grid=10, eval_episodes=30,
)


def test_preset_m2td3_is_the_references():
    c = config_lib.make(env="hopper1", algo="m2td3", preset="m2td3")
    assert {k: getattr(c, k) for k in M2TD3} == M2TD3
    assert c.train_freq == c.gradient_steps  # update-to-data ratio 1, as the reference
    assert not c.m2td3_omega_std_decay  # sigma never decays in M2TD3


def test_each_family_defaults_to_its_reference_preset():
    """No preset named: the TD3 family gets paper, M2TD3 m2td3, the SAC family sac (recorded in
    the Config, so in config.json); a named preset wins."""
    for algo, env, preset, table in (("td3", "hopper", "paper", PAPER), ("auto", "hopper", "paper", PAPER),
                                     ("m2td3", "hopper1", "m2td3", M2TD3), ("soft_m2td3", "hopper1", "m2td3", M2TD3)):
        c = config_lib.make(env=env, algo=algo)
        assert c.preset == preset and c == config_lib.make(env=env, algo=algo, preset=preset)
        assert {k: getattr(c, k) for k in table if k not in ("arms", "eta", "bandit") or algo == "auto"} == \
            {k: v for k, v in table.items() if k not in ("arms", "eta", "bandit") or algo == "auto"}
    assert config_lib.make(env="hopper1", algo="m2td3", preset="paper").critic_lr == 3e-3
    assert config_lib.make(env="hopper1", algo="m2td3").m2td3_expl_noise == "shared"


# preset=smoke: the family's reference preset with these keys changed (docs/methods.md#presets)
SMOKE_SIZES = dict(steps=30_000, learning_starts=5_000, buffer_size=30_000, hidden=[64, 64], chunk_steps=5_000, ckpt_every=0)


def test_smoke_keeps_each_familys_update_rules():
    td3 = config_lib.make(preset="smoke")
    assert {k: getattr(td3, k) for k in SMOKE_SIZES} == SMOKE_SIZES
    assert (td3.env, td3.num_envs, td3.train_freq, td3.gradient_steps, td3.batch_size, td3.actor_lr, td3.critic_lr,
            td3.init) == ("hopper", 10, 100, 100, 128, 1e-3, 1e-3, "flax")
    for algo, env, ref in (("sac", "hopper", "sac"), ("m2td3", "hopper1", "m2td3")):
        smoke = config_lib.make(algo=algo, preset="smoke")
        full = config_lib.make(algo=algo, env=env, preset=ref)
        changed = {k for k in config_lib.FIELDS if getattr(smoke, k) != getattr(full, k)}
        assert changed == set(SMOKE_SIZES) | {"preset"}, changed
        assert smoke.env == env and {k: getattr(smoke, k) for k in SMOKE_SIZES} == SMOKE_SIZES


def test_saved_configs_without_the_newer_keys_keep_their_arithmetic():
    """A run folder written before m2td3_expl_noise, m2td3_critic_action and sac_log_prob existed
    resumes (and evaluates) with the forms it trained with; a saved complete config round-trips."""
    import dataclasses

    for algo, env, want in (("m2td3", "hopper1", ("per_dim", "unit", "sb3")), ("sac", "hopper", ("shared", "raw", "exact")),
                            ("td3", "hopper", ("shared", "raw", "sb3"))):
        c = config_lib.make(algo=algo, env=env)
        d = dataclasses.asdict(c)
        assert config_lib.from_dict(d) == c
        for k in ("m2td3_expl_noise", "m2td3_critic_action", "sac_log_prob"):
            del d[k]
        old = config_lib.from_dict(d)
        assert (old.m2td3_expl_noise, old.m2td3_critic_action, old.sac_log_prob) == want
