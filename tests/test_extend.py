"""Extending the engine through its public registration path alone: a new algorithm is one module
plus its registry entry, a new env one record plus its class.

The module below is the whole of a new algorithm, DDPG (one critic, L2 loss, an actor step and
target update after every critic step), built from the engine's pieces (``networks``,
``losses``, ``replay``, ``algos.base``), with two config keys of its own, one of them swept over
runs in one program (its targets' polyak step, ``ddpg_tau=0.005,0.02``, as expectrl sweeps alpha). The env is the point
mass on a spring, a class of a few lines over the toy. Both are registered
(``algos.register``, ``envs.register``) and nothing else of the package is touched; the family
trains through the run shell (``make_train`` under it), writes a complete run folder, is
evaluated on the record's set, and is
unregistered again, leaving the registry, ``Config`` and ``--help`` as they were.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, List, Optional

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import struct

from expectjax import algos, envs
from expectjax import config as config_lib
from expectjax import losses, networks, replay
from expectjax.algos.base import Learner, all_finite, delay_cycle, reference_or_uniform_omega
from expectjax.envs.toy import PointMass
from expectjax.keys import key


# ------------------------------------------------------------------------------ the new env's class
class Spring(PointMass):
    """The point mass tied to the origin by a spring: ``a - stiffness x`` pushes it."""

    def __init__(self, episode_length: int = 30, set_dim: int = 1, stiffness: float = 0.5):
        super().__init__(episode_length, set_dim)
        self.stiffness = stiffness

    def step(self, state, action):
        x = state.pipeline_state[0]
        return super().step(state, action - self.stiffness * x)


SPRING = envs.EnvRecord("spring", None, "Spring", module=__name__, kwargs=dict(stiffness=0.5),
                        capabilities={envs.records.UNCERTAINTY_SET})


# ------------------------------------------------------------------------------ the new algorithm's module
@dataclasses.dataclass
class DDPGKeys:
    """DDPG's own keys."""

    ddpg_expl_noise: float = key(0.2, "std of DDPG's Gaussian exploration noise (the common expl_noise is TD3's)")
    ddpg_tau: Optional[List[float]] = key(None, "polyak step(s) of DDPG's targets (default 0.005); ddpg_tau=0.005,0.02 sweeps in one program")


@struct.dataclass
class DDPGState:
    actor: Any
    critic: Any
    actor_targ: Any
    critic_targ: Any
    actor_opt: Any
    critic_opt: Any
    tau: Any  # the run's swept polyak step (hyper["ddpg_tau"])


def make_ddpg(config, env) -> Learner:
    c = config
    actor = networks.Actor(tuple(c.hidden), env.action_size, 1, weight_init=c.init)
    critic = networks.Critic(tuple(c.hidden), 1, weight_init=c.init)
    actor_tx, critic_tx = optax.adam(c.actor_lr), optax.adam(c.critic_lr)

    def act(params, obs, head):
        return actor.apply(params, obs)[..., 0, :]

    def init(keys, hyper) -> DDPGState:  # hyper: {"ddpg_tau": this run's value} (the entry's Sweep)
        obs, a = jnp.zeros((env.observation_size,)), jnp.zeros((env.action_size,))
        pa, pc = actor.init(keys[0], obs), critic.init(keys[1], obs, a)
        return DDPGState(pa, pc, pa, pc, actor_tx.init(pa), critic_tx.init(pc), jnp.float32(hyper["ddpg_tau"]))

    def explore(ls, slots, obs, k):
        a = act(ls.actor, obs, 0)
        return jnp.clip(a + c.ddpg_expl_noise * jax.random.normal(k, a.shape), -1.0, 1.0)

    def critic_step(ls, b: replay.Transition, k):
        y = losses.td_target(b.rew, b.term, critic.apply(ls.critic_targ, b.next_obs, act(ls.actor_targ, b.next_obs, 0))[..., 0],
                             c.gamma)

        def loss_fn(p):
            q = critic.apply(p, b.obs, b.act)[..., 0]
            return losses.critic_loss(q, y, "l2"), jnp.mean(q)

        (loss, q), g = jax.value_and_grad(loss_fn, has_aux=True)(ls.critic)
        up, opt = critic_tx.update(g, ls.critic_opt, ls.critic)
        return ls.replace(critic=optax.apply_updates(ls.critic, up), critic_opt=opt), (loss, q)

    def actor_step(ls, b: replay.Transition):
        loss, g = jax.value_and_grad(lambda p: losses.actor_loss(critic.apply(ls.critic, b.obs, act(p, b.obs, 0))))(ls.actor)
        up, opt = actor_tx.update(g, ls.actor_opt, ls.actor)
        pa = optax.apply_updates(ls.actor, up)
        return ls.replace(actor=pa, actor_opt=opt, actor_targ=optax.incremental_update(pa, ls.actor_targ, ls.tau),
                          critic_targ=optax.incremental_update(ls.critic, ls.critic_targ, ls.tau)), loss

    def update(ls, rb, k):
        def one(ls, k):
            ls, (closs, aloss, q) = delay_cycle(ls, rb, k, critic_step, actor_step, policy_delay=1, batch_size=c.batch_size)
            return ls, (closs[0], aloss, q[0])

        ls, (closs, aloss, q) = jax.lax.scan(one, ls, jax.random.split(k, c.gradient_steps))
        return ls, {"critic_loss": jnp.mean(closs), "actor_loss": jnp.mean(aloss), "q": jnp.mean(q)}

    def value(critic_params, actor_params, obs, omega, head):
        q = critic.apply(critic_params, obs, act(actor_params, obs, head))[0]
        return q, q

    return Learner(
        init=init, init_slots=lambda ls, k, n: (), explore=explore,
        end_episodes=lambda ls, slots, done, ret, length, warmup, k: (ls, slots),
        sample_omega=reference_or_uniform_omega(env.uset, c.dr), update=update,
        metric_names=("critic_loss", "actor_loss", "q"), state_metrics=lambda ls: {},
        params_finite=lambda ls: all_finite((ls.actor, ls.critic)), act=act,
        policy=lambda ls: (ls.actor, jnp.zeros((), jnp.int32)),
        saved=lambda ls: {"actor": ls.actor, "critic": ls.critic, "head": jnp.zeros((), jnp.int32)},
        value=value, actor=actor, store_omega=False, timeouts_terminal=False, fixed_reset=False, parts=None,
    )


def _validate_ddpg(c) -> None:
    if c.ddpg_expl_noise < 0:
        raise config_lib.ConfigError(f"ddpg_expl_noise must be >= 0; got {c.ddpg_expl_noise}")
    if not all(0.0 < t <= 1.0 for t in c.ddpg_tau or ()):
        raise config_lib.ConfigError(f"ddpg_tau values must lie in (0, 1]; got {c.ddpg_tau}")


DDPG = algos.Entry(names=("ddpg",), make=make_ddpg, summary="ddpg (one critic, L2, an actor step per critic step)",
                   title="DDPG", keys=DDPGKeys, validate=_validate_ddpg, sweep=algos.Sweep("ddpg_tau", 0.005, ("ddpg",)),
                   smoke=lambda: dict(env="spring", steps=2000, learning_starts=500, hidden=[16, 16]))

TINY = dict(env="spring", algo="ddpg", steps=1200, learning_starts=400, train_freq=100, gradient_steps=20, num_envs=4,
            hidden=[16, 16], batch_size=32, buffer_size=2000, chunk_steps=400, init="flax")


@pytest.fixture(scope="module")
def registered():
    before = (algos.REGISTRY, config_lib.Config, envs.registry.NAMES)
    algos.register(DDPG)
    envs.register(SPRING)
    try:
        yield
    finally:
        algos.unregister("ddpg")
        envs.unregister("spring")
        assert (algos.REGISTRY, config_lib.Config, envs.registry.NAMES) == before


def test_a_registered_family_and_env_are_known_everywhere(registered):
    from expectjax import run

    c = config_lib.make(**TINY)
    assert (c.algo, c.env, c.ddpg_expl_noise, c.preset) == ("ddpg", "spring", 0.2, "paper")
    assert "spring" in envs.NAMES and envs.capabilities("spring") == {envs.records.UNCERTAINTY_SET}
    assert isinstance(envs.make("spring"), Spring) and envs.make("spring").stiffness == 0.5
    assert config_lib.make(**{**TINY, "dr": True}).dr  # the record's capability: a set to randomise
    assert run.run_specs(c)[0].alpha is None and len(run.run_specs(config_lib.make(**{**TINY, "seeds": 3}))) == 3
    specs = run.run_specs(config_lib.make(**{**TINY, "seeds": 2, "ddpg_tau": [0.005, 0.02]}))
    assert [(s.seed, s.key, s.value, s.name) for s in specs] == [
        (0, "ddpg_tau", 0.005, "seed0_ddpg_tau0.005"), (1, "ddpg_tau", 0.005, "seed1_ddpg_tau0.005"),
        (0, "ddpg_tau", 0.02, "seed0_ddpg_tau0.02"), (1, "ddpg_tau", 0.02, "seed1_ddpg_tau0.02")]
    assert run.run_specs(c)[0].name == "seed0_ddpg_tau0.005"  # the sweep's default value
    for bad, needle in (({"ddpg_expl_noise": -1.0}, "ddpg_expl_noise must be >= 0"),
                        ({"alpha": [0.3]}, "alpha applies to algo=expectrl|expectsac only"),
                        ({"eta": 0.5}, "eta applies to algo=td3|td3_single|expectrl|auto only"),
                        ({"flat_update": True}, "flat_update=true applies to the TD3 family"),
                        ({"ddpg_tau": [0.0]}, r"ddpg_tau values must lie in \(0, 1\]")):
        with pytest.raises(config_lib.ConfigError, match=needle):
            config_lib.make(**{**TINY, **bad})
    with pytest.raises(config_lib.ConfigError, match="ddpg_expl_noise applies to algo=ddpg only"):
        config_lib.make(env="pointmass", algo="td3", ddpg_expl_noise=0.3)
    with pytest.raises(config_lib.ConfigError, match="ddpg_tau applies to algo=ddpg only"):
        config_lib.make(env="pointmass", algo="td3", ddpg_tau=[0.01])
    with pytest.raises(config_lib.ConfigError, match="algo=m2td3 needs an uncertainty set"):
        config_lib.make(env="hopper", algo="m2td3")
    assert config_lib.make(env="spring", algo="m2td3").env == "spring"  # asked of the record, not a name list
    text = run._help()
    algo_line = next(line for line in text.splitlines() if line.startswith("  algo="))
    assert "| expectsac | ddpg (one critic, L2, an actor step per critic step); expectjax/algos" in algo_line
    assert algo_line.endswith("sac_single, expectsac, ddpg]")
    assert "ddpg only (expectjax/algos; default preset=paper; sweeps ddpg_tau= for algo=ddpg):" in text
    assert "  ddpg_expl_noise=0.2  std of DDPG's Gaussian exploration noise" in text
    assert config_lib.make(algo="ddpg", preset="smoke").env == "spring"
    with pytest.raises(ValueError, match="registered already"):
        algos.register(DDPG)
    with pytest.raises(ValueError, match="given twice"):
        envs.register(SPRING)


def test_the_family_trains_and_evaluates_through_the_run_shell(registered, tmp_path):
    """Two seeds at each of two values of the family's own swept key, in one program: every file
    names the runs by that key (runs.json's ``hyper``, the run names, eval.csv's column, the
    plots' groups)."""
    from expectjax import plots, run
    from expectjax.layout import RunFolder, sweep_label

    out = tmp_path / "ddpg"
    argv = [f"{k}={config_lib._dump(v)}" for k, v in TINY.items()]
    assert run.main(argv + ["seeds=2", "ddpg_tau=0.005,0.02", "progress=false", "tensorboard=false", "eval=true",
                            "eval_grid=2", "eval_every=800", "eval_episodes=2", f"out={out}"]) == 0
    rf = RunFolder(out)
    names = ["seed0_ddpg_tau0.005", "seed1_ddpg_tau0.005", "seed0_ddpg_tau0.02", "seed1_ddpg_tau0.02"]
    taus = [0.005, 0.005, 0.02, 0.02]
    assert rf.read_runs() == [{"index": i, "seed": i % 2, "alpha": None, "hyper": {"ddpg_tau": t}, "name": n}
                              for i, (t, n) in enumerate(zip(taus, names))]
    rows = rf.read_jsonl(rf.metrics)
    assert [r["step"] for r in rows] == [400] * 4 + [800] * 4 + [1200] * 4
    assert [r["hyper"] for r in rows[:4]] == [{"ddpg_tau": t} for t in taus] and all(r["alpha"] is None for r in rows)
    assert rows[1]["critic_loss"] is None and all(r["critic_loss"] is not None and r["episodes"] > 0 for r in rows[4:])
    assert sorted(p.name for p in rf.params_dir.iterdir()) == sorted(f"run{i}_{n}.msgpack" for i, n in enumerate(names))
    assert list(rf.read_summary()["final_return"]) == names
    ev = rf.read_eval()
    assert ev["algo"] == "ddpg" and len(ev["runs"]) == 4 and all(r["worst"] is not None for r in ev["runs"])
    assert [(r["name"], r["alpha"], r["hyper"]) for r in ev["runs"]] == [(n, None, {"ddpg_tau": t}) for n, t in zip(names, taus)]
    assert rf.eval_csv.read_text().splitlines()[0].startswith("run,seed,ddpg_tau,")
    assert rf.eval_csv.read_text().splitlines()[1].startswith("0,0,0.005,")
    evals = rf.read_jsonl(rf.evals)
    assert [(r["step"], r["hyper"]) for r in evals] == [(800, {"ddpg_tau": t}) for t in taus]
    labels = ["ddpg_tau=0.005", "ddpg_tau=0.02"]
    assert sorted(plots.curves_from_metrics(rows)) == labels and sorted({sweep_label(r) for r in ev["runs"]}) == labels
    assert sorted(plots.value_estimates_from_evals(evals, ev, 1200)) == labels
    cfg = rf.read_config()
    assert cfg["ddpg_expl_noise"] == 0.2 and cfg["ddpg_tau"] == [0.005, 0.02]
