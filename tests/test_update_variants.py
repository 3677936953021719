"""The speed options of the training program compute the same thing as the plain program."""

import jax
import numpy as np
import pytest

from conftest import Compiled, toy_config

ITERS = 14  # learning_starts 1000 / train_freq 100: 4 learning iterations of 100 gradient steps
SEEDS, ALPHAS = [0, 1], [0.3, 0.3]


def _train(compiled):
    st = compiled.start(SEEDS, ALPHAS)
    st, m = compiled.chunk(st, 0, ITERS)
    return jax.device_get(st), jax.device_get(m)


def _params(st):
    return jax.tree_util.tree_leaves((st.learner.actor, st.learner.critic, st.learner.actor_targ, st.learner.critic_targ))


@pytest.fixture(scope="module")
def plain(toy_expectrl):
    """The plain program (``update_unroll=1``, no fused Adam): the session's toy program on a CPU,
    where the default is that program (test_update_unroll_default_is_the_backends), its own
    program on a GPU, where the default unrolls."""
    if jax.default_backend() == "gpu":
        return Compiled(toy_config(algo="expectrl", update_unroll=1))
    return toy_expectrl


@pytest.fixture(scope="module")
def plain_run(plain):
    return _train(plain)


@pytest.mark.parametrize("variant", [dict(update_unroll=5), dict(fused_adam=True), dict(update_unroll=2, fused_adam=True)])
def test_variant_equals_plain_program(plain, plain_run, variant):
    st0, m0 = plain_run
    compiled = Compiled(toy_config(algo="expectrl", **variant))
    # the option is in effect: another program (unroll), a flat optimiser state (fused Adam)
    start = compiled.start(SEEDS, ALPHAS)
    plain_start = plain.start(SEEDS, ALPHAS)
    assert compiled.chunk.lower(start, 0, ITERS).as_text() != plain.chunk.lower(plain_start, 0, ITERS).as_text()
    flat_opt = all(x.ndim <= 2 for x in jax.tree_util.tree_leaves(start.learner.critic_opt))  # (runs, n_params) vectors
    assert flat_opt == variant.get("fused_adam", False)
    st1, m1 = _train(compiled)
    assert int(st1.learner.n_updates[0]) == int(st0.learner.n_updates[0]) == 400
    assert int(st1.learner.n_actor_updates[0]) == 200
    moved = max(float(np.max(np.abs(a - b))) for a, b in zip(_params(st0), _params(jax.device_get(plain_start))))
    assert moved > 1e-3  # training moved the parameters, so the equality below is not vacuous
    diff = max(float(np.max(np.abs(a - b))) for a, b in zip(_params(st0), _params(st1)))
    # floating-point reassociation only (XLA may fuse a flattened / unrolled program differently)
    assert diff <= 1e-5, f"{variant}: max |param difference| {diff}"
    np.testing.assert_allclose(m1["critic_loss"], m0["critic_loss"], rtol=1e-4)


def test_update_unroll_default_is_the_backends(toy_expectrl, monkeypatch):
    """update_unroll=None, the default: 5 for the TD3 family on a GPU (the fastest exact row of
    gpu_suite.sh bench, docs/performance.md), 1 on a CPU; an explicit value wins. Checked on the
    lowered programs, so a default that stopped reaching the scan would fail here."""
    from expectjax.algos.base import update_unroll

    assert toy_config().update_unroll is None
    start = toy_expectrl.start(SEEDS, ALPHAS)
    text = lambda comp: comp.chunk.lower(start, 0, ITERS).as_text()  # noqa: E731
    plain, unrolled = (text(Compiled(toy_config(algo="expectrl", update_unroll=u))) for u in (1, 5))
    assert plain != unrolled
    # the session's default program is the one of the backend the suite runs on
    assert text(toy_expectrl) == (unrolled if jax.default_backend() == "gpu" else plain)
    for backend, want in (("cpu", plain), ("gpu", unrolled)):
        monkeypatch.setattr(jax, "default_backend", lambda b=backend: b)
        assert update_unroll(toy_config()) == (5 if backend == "gpu" else 1)
        assert update_unroll(toy_config(update_unroll=2)) == 2
        assert text(Compiled(toy_config(algo="expectrl"))) == want


@pytest.fixture(scope="module")
def fused_runs(toy_expectrl):
    """algo -> {variant: (start state, trained state)} for fused_adam=true and flat_update=true."""
    out = {}
    for algo in ("expectrl", "td3"):
        for v in ("fused_adam", "flat_update"):
            compiled = Compiled(toy_config(algo=algo, **{v: True}))
            out.setdefault(algo, {})[v] = (jax.device_get(compiled.start(SEEDS, ALPHAS)), _train(compiled)[0])
    return out


@pytest.mark.parametrize("algo", ["expectrl", "td3"])
def test_flat_update_is_fused_adam_bit_for_bit(fused_runs, algo):
    """flat_update=true (parameters, targets and moments as flat vectors over the update, one
    Polyak pass) gives fused_adam=true's numbers exactly; fused_adam=true is the per-leaf
    program's up to the last bits (test_variant_equals_plain_program)."""
    (start, fused), (_, flat) = fused_runs[algo]["fused_adam"], fused_runs[algo]["flat_update"]
    assert int(flat.learner.n_updates[0]) == 400 and int(flat.learner.n_actor_updates[0]) == 200
    moved = max(float(np.max(np.abs(a - b))) for a, b in zip(_params(fused), _params(start)))
    assert moved > 1e-3  # training moved the parameters
    for name in ("actor", "critic", "actor_targ", "critic_targ", "actor_opt", "critic_opt"):
        a, b = jax.tree_util.tree_leaves(getattr(fused.learner, name)), jax.tree_util.tree_leaves(getattr(flat.learner, name))
        assert len(a) == len(b) and all(x.shape == y.shape and x.dtype == y.dtype for x, y in zip(a, b)), name
        assert all(np.array_equal(x, y) for x, y in zip(a, b)), f"{algo} {name} differs"
    # the state between iterations keeps the per-leaf parameter trees (checkpoints, evaluation)
    assert jax.tree_util.tree_structure(flat.learner.critic_targ) == jax.tree_util.tree_structure(start.learner.critic)


def test_flat_update_needs_the_td3_family():
    from expectjax import config as config_lib
    from expectjax.errors import ConfigError

    with pytest.raises(ConfigError, match="flat_update=true applies to the TD3 family"):
        config_lib.make(env="pointmass", algo="sac", flat_update=True)


def test_batched_resets_give_the_same_training_bit_for_bit():
    """batched_resets=true computes an iteration's resets for all its env steps in one batched
    call before them (here 25 steps x 4 slots): the same keys and omegas (dr=true draws them), so
    the whole training state after warm-up and learning iterations is the plain program's."""
    plain, batched = (Compiled(toy_config(algo="expectrl", dr=True, batched_resets=b)) for b in (False, True))
    (st0, m0), (st1, m1) = _train(plain), _train(batched)
    assert float(np.sum(m0["episodes"])) > 20  # episodes ended and restarted in every run
    assert len(np.unique(np.asarray(st0.env_state.info["omega"]))) > 1  # DR drew different omegas
    raw = lambda x: jax.random.key_data(x) if jax.numpy.issubdtype(x.dtype, jax.dtypes.prng_key) else x  # noqa: E731
    a, b = jax.tree_util.tree_leaves(st0), jax.tree_util.tree_leaves(st1)
    assert len(a) == len(b) == 78  # every leaf of the state, the slots' warm-up flag included
    for x, y in zip(a, b):
        np.testing.assert_array_equal(raw(x), raw(y))
    for k in m0:
        np.testing.assert_array_equal(m0[k], m1[k])


@pytest.mark.parametrize("algo", ["td3", "expectrl", "sac", "expectsac"])
@pytest.mark.parametrize("dr", [False, True])
def test_td3_and_sac_draw_new_episodes_omega_the_same_way(algo, dr):
    """TD3's and SAC's learners share one omega sampler (algos/base.py): with dr=true, n points
    drawn uniformly from the toy set with the step's key; else n copies of the reference. Neither
    reads the learner state or the slots (None here), which is what batched_resets needs."""
    import jax.numpy as jnp

    from expectjax.algos import make_learner
    from expectjax.envs.toy import PointMass

    env = PointMass()
    L = make_learner(toy_config(algo=algo, dr=dr), env)
    key = jax.random.key(3)
    got = np.asarray(L.sample_omega(None, None, key, 5, jnp.bool_(False)))
    want = env.uset.sample(key, 5) if dr else np.broadcast_to(env.uset.reference, (5, 1))
    np.testing.assert_array_equal(got, want)
    assert got.dtype == np.float32
    if dr:
        assert len(np.unique(got)) == 5 and np.all((got >= env.uset.low) & (got <= env.uset.high))


def test_batched_resets_refused_for_m2td3():
    from expectjax import config as config_lib
    from expectjax.errors import ConfigError

    with pytest.raises(ConfigError, match="batched_resets=true is refused for algo=m2td3"):
        config_lib.make(env="pointmass", algo="m2td3", batched_resets=True)
