"""Domain randomisation and AutoExpectRL inside the jitted loop (toy env: seconds to compile)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from expectjax import bandit
from tests.conftest import Compiled, toy_config


def take(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def rollout(comp: Compiled, seed: int, n_steps: int, random_phase: bool):
    """n_steps batched env steps of one run; per step, every slot's omega, done, head, head_prob,
    and the summed return of the episodes that ended (with one slot: that episode's return)."""
    ts = take(comp.start([seed]), 0)
    step = jax.jit(comp.trainer.collect_step)

    def body(ts, key):
        before = ts
        ts, (_, ret_sum, _) = step(ts, (key, jnp.bool_(random_phase)))
        ended = ts.ep_length == 0
        rec = dict(omega=before.env_state.info["omega"], done=ended, head=before.slots.head, head_prob=before.slots.head_prob,
                   ret_sum=ret_sum, bandit_w=ts.learner.bandit.w)
        return ts, rec

    ts, recs = jax.lax.scan(jax.jit(body), ts, jax.random.split(jax.random.key(seed + 100), n_steps))
    return ts, jax.device_get(recs)


@pytest.fixture(scope="module")
def dr16():
    return Compiled(toy_config(algo="expectrl", dr=True, num_envs=16, train_freq=96, chunk_steps=960))


def test_dr_changes_omega_only_at_episode_boundaries(dr16):
    ts, r = rollout(dr16, 0, 300, True)
    om = r["omega"][..., 0]  # (T, N)
    changed = om[1:] != om[:-1]
    assert changed.any()
    assert not (changed & ~r["done"][:-1]).any(), "omega changed mid-episode"
    assert (changed == r["done"][:-1]).mean() > 0.99  # a fresh draw almost surely differs
    # two env slots draw different omegas; samples cover the set
    assert len(np.unique(om[0])) == om.shape[1]
    s = dr16.env.uset
    lo, hi = float(s.low[0]), float(s.high[0])
    assert om.min() >= lo and om.max() <= hi
    assert om.min() < lo + 0.1 * (hi - lo) and om.max() > hi - 0.1 * (hi - lo)


def test_nominal_training_uses_exactly_the_reference(toy_expectrl):
    _, r = rollout(toy_expectrl, 1, 120, True)
    assert r["done"].any()
    np.testing.assert_array_equal(r["omega"], np.broadcast_to(toy_expectrl.env.uset.reference, r["omega"].shape))


def test_dr_training_runs_vmapped_over_seeds_and_alphas(dr16):
    st = dr16.start([0, 1], [0.2, 0.4])
    st, m = dr16.chunk(st, 0, 12)
    assert np.isfinite(np.asarray(m["critic_loss"])).all()
    om = np.asarray(st.env_state.info["omega"])
    assert not np.array_equal(om[0], om[1])


@pytest.fixture(scope="module", params=["paper", "top"])
def auto1(request):
    return request.param, Compiled(toy_config(algo="auto", num_envs=1, bandit=request.param))


def test_bandit_in_the_loop_is_its_rule(auto1):
    """num_envs = 1: replaying the recorded (arm, p(arm), return) of each finished episode through
    the bandit's rule (the paper's w(d_m) += eta (R_m - R_{m-1}) / p_m(d_m), or bandit=top's
    standardised step) gives the carried bandit state exactly; the next episode's arm is drawn
    from the updated weights."""
    rule, auto1 = auto1
    ts, r = rollout(auto1, 2, 400, False)
    ends = np.nonzero(r["done"][:, 0])[0]
    assert len(ends) >= 5
    b = bandit.init(4, rule)
    for t in ends:
        b = bandit.update(b, int(r["head"][t, 0]), float(r["head_prob"][t, 0]), float(r["ret_sum"][t]), 0.2)
    np.testing.assert_allclose(ts.learner.bandit.w, b.w, rtol=1e-5, atol=1e-6)
    assert not np.allclose(b.w, 0.0), "the bandit never moved"
    if rule == "top":
        assert int(ts.learner.bandit.n_feedback) == min(len(ends) - 1, bandit.TOP_WINDOW)
    # the probability of the arm drawn after an episode is the softmax of the weights then
    for t in ends[:-1]:
        p = np.asarray(jax.nn.softmax(r["bandit_w"][t]))
        arm = int(r["head"][t + 1, 0])
        assert r["head_prob"][t + 1, 0] == pytest.approx(p[arm], rel=1e-5)


def test_episodes_begun_in_the_warm_up_do_not_update_the_bandit():
    """num_envs = 1: uniform random actions (the warm-up) for the first steps, the heads' own
    after. The episode running when the warm-up ends took random actions, so its end leaves the
    bandit as it was; the next episode, played by its head throughout, updates it."""
    comp = Compiled(toy_config(algo="auto", num_envs=1))
    ts = take(comp.start([3]), 0)
    step = jax.jit(comp.trainer.collect_step)
    keys = jax.random.split(jax.random.key(7), 400)
    t = 0
    while True:  # warm-up steps until an episode is under way (not just begun) at the switch
        ts, _ = step(ts, (keys[t], jnp.bool_(True)))
        t += 1
        if t >= 25 and int(ts.ep_length[0]) >= 3:
            break
    assert bool(ts.slots.random[0])
    n0 = int(ts.learner.bandit.n_episodes)
    ended = []  # the bandit's episode count and last folded return at each episode end
    while len(ended) < 2 and t < len(keys):
        ts, (_, ret_sum, _) = step(ts, (keys[t], jnp.bool_(False)))
        t += 1
        if int(ts.ep_length[0]) == 0:
            ended.append((int(ts.learner.bandit.n_episodes), float(ts.learner.bandit.prev_return), float(ret_sum)))
            assert not bool(ts.slots.random[0])  # the next episode starts clean
    assert len(ended) == 2, "the toy's episodes did not end"
    assert ended[0][0] == n0  # the straddling episode: not folded in
    assert ended[1][0] == n0 + 1 and ended[1][1] == pytest.approx(ended[1][2])  # the clean one is


def test_auto_logs_arm_probabilities(toy_auto):
    st, m = toy_auto.chunk(toy_auto.start([0, 1]), 0, 15)
    p = np.asarray(m["arm_probs"])
    assert p.shape == (2, 4)
    np.testing.assert_allclose(p.sum(-1), 1.0, rtol=1e-5)
    assert not np.allclose(p, 0.25), "the bandit never moved"
    head = jax.vmap(toy_auto.trainer.policy_head)(st)
    np.testing.assert_array_equal(head, np.argmax(p, -1))
