"""Exact tabular checks of the paper's expectile theory (expectjax.theory.tabular).

Paper: "Bootstrapping Expectiles in RL", Sec. 2.3 (expectile + uncertainty set E),
Sec. 3.1 Eq. (eq:exp_robust) (expectile Bellman operator), Theorem 3.1
(gamma-contraction) and Theorem 3.2 (expectile value == robust value over E).

The expectile side (sort + first-order condition) and the robust side (scipy
linprog over E, or brute force over the vertices of E) share no code.
"""

import numpy as np
import pytest
from scipy.optimize import brentq

from expectjax.theory import (
    expectile,
    expectile_bellman,
    expectile_foc,
    expectile_value_iteration,
    greedy_policy,
    next_state_values,
    policy_value,
    random_mdp,
    random_policy,
    robust_bellman,
    robust_expectation_lp,
    robust_expectation_vertices,
    robust_value_iteration,
    uncertainty_set_bounds,
)

SIZES = [(3, 2), (5, 3), (8, 2), (8, 3)]
ROBUST_ALPHAS = [0.1, 0.2, 0.3, 0.4, 0.5]
THM2_TOL = 1e-7


def _random_dists(rng, n_dists=200, max_n=8):
    out = []
    for _ in range(n_dists):
        n = int(rng.integers(1, max_n + 1))
        x = rng.normal(size=n) * rng.choice([0.1, 1.0, 10.0])
        if n > 2 and rng.random() < 0.3:  # ties
            x[1] = x[0]
        p = rng.dirichlet(np.ones(n) * rng.choice([0.3, 1.0, 5.0]))
        if n > 2 and rng.random() < 0.3:  # zero-probability support points
            p[-1] = 0.0
            p /= p.sum()
        out.append((x, p))
    return out


# ----------------------------------------------------------------- expectile
def test_expectile_solves_first_order_condition_and_matches_root_finder():
    rng = np.random.default_rng(0)
    worst = 0.0
    for x, p in _random_dists(rng):
        for alpha in [0.01, 0.1, 0.25, 0.5, 0.75, 0.9, 0.99]:
            m = expectile(x, p, alpha)
            scale = max(1.0, np.abs(x).max())
            res = abs(expectile_foc(m, x, p, alpha)) / scale
            worst = max(worst, res)
            assert res < 1e-10
            assert x[p > 0].min() - 1e-12 <= m <= x[p > 0].max() + 1e-12
            if np.ptp(x[p > 0]) > 0:  # independent root finder on the FOC
                f = lambda t: expectile_foc(t, x, p, alpha)  # noqa: E731
                ref = brentq(f, x.min() - 1, x.max() + 1, xtol=1e-14, rtol=1e-15)
                assert abs(m - ref) < 1e-10 * scale
    print(f"\nmax |FOC residual| / scale = {worst:.2e}")


def test_expectile_is_argmin_of_asymmetric_square_loss():
    rng = np.random.default_rng(1)
    for x, p in _random_dists(rng, 30):
        for alpha in [0.1, 0.3, 0.8]:
            m = expectile(x, p, alpha)
            loss = lambda t: np.sum(p * np.abs(alpha - (x - t < 0)) * (x - t) ** 2)  # noqa: E731
            for dt in [1e-3, -1e-3, 1e-1, -1e-1]:
                assert loss(m) <= loss(m + dt) + 1e-15


def test_expectile_is_mean_at_one_half():
    rng = np.random.default_rng(2)
    for x, p in _random_dists(rng):
        assert abs(expectile(x, p, 0.5) - p @ x) < 1e-12 * max(1.0, np.abs(x).max())


def test_expectile_strictly_increasing_in_alpha():
    rng = np.random.default_rng(3)
    alphas = np.linspace(0.01, 0.99, 60)
    for x, p in _random_dists(rng, 100):
        ms = np.array([expectile(x, p, a) for a in alphas])
        if np.ptp(x[p > 0]) > 0:
            assert np.all(np.diff(ms) > 0)
        else:
            assert np.allclose(ms, x[p > 0][0])


def test_expectile_limits_min_and_max_of_support():
    # From the FOC: (1-a) p_min (m - min) <= (1-a) E[(m-X)+] = a E[(X-m)+] <= a (max - min),
    # so 0 <= m - min <= a/(1-a) * (max - min) / p_min; symmetrically at the top.
    rng = np.random.default_rng(4)
    for x, p in _random_dists(rng, 100):
        supp = p > 0
        lo, hi = x[supp].min(), x[supp].max()
        p_lo, p_hi = p[supp & (x == lo)].sum(), p[supp & (x == hi)].sum()
        for a in [1e-2, 1e-4, 1e-7]:
            m = expectile(x, p, a)
            assert -1e-12 <= m - lo <= a / (1 - a) * (hi - lo) / p_lo + 1e-12
            m = expectile(x, p, 1 - a)
            assert -1e-12 <= hi - m <= a / (1 - a) * (hi - lo) / p_hi + 1e-12
        assert abs(expectile(x, p, 1e-9) - lo) < 1e-6 * max(1, hi - lo) / p_lo
        assert abs(expectile(x, p, 1 - 1e-9) - hi) < 1e-6 * max(1, hi - lo) / p_hi


def test_expectile_two_point_hand_computed():
    # X = 0 w.p. 1-p, X = b w.p. p.  FOC: a*p*(b - m) = (1-a)*(1-p)*m
    #   => m = b * a p / (a p + (1-a)(1-p)).
    # (i)   b=1, p=1/2, a=0.2:  m = 0.1 / (0.1 + 0.4)   = 0.2
    # (ii)  b=10, p=3/4, a=0.1: m = 10 * 0.075 / (0.075 + 0.225) = 2.5
    # (iii) b=1, p=0.1, a=0.1:  m = 0.01 / (0.01 + 0.81) = 1/82
    # (iv)  b=4, p=1/2, a=0.8:  m = 4 * 0.4 / (0.4 + 0.1) = 3.2
    # (v)   b=1, p=0.3, a=0.5:  mean = 0.3
    cases = [(1.0, 0.5, 0.2, 0.2), (10.0, 0.75, 0.1, 2.5), (1.0, 0.1, 0.1, 1 / 82),
             (4.0, 0.5, 0.8, 3.2), (1.0, 0.3, 0.5, 0.3)]
    for b, p, a, m in cases:
        assert expectile([0.0, b], [1 - p, p], a) == pytest.approx(m, abs=1e-14)
        assert expectile([b, 0.0], [p, 1 - p], a) == pytest.approx(m, abs=1e-14)  # order-free
        if a <= 0.5:  # robust side by hand: min q_b s.t. (1-q_b)/(1-p) <= (1-a)/a * q_b/p
            assert robust_expectation_lp([0.0, b], [1 - p, p], a) == pytest.approx(m, abs=1e-12)


def test_expectile_vectorised_and_degenerate():
    rng = np.random.default_rng(5)
    x = rng.normal(size=(4, 3, 6))
    p = rng.dirichlet(np.ones(6), size=(4, 3))
    m = expectile(x, p, 0.3)
    assert m.shape == (4, 3)
    for i in range(4):
        for j in range(3):
            assert m[i, j] == pytest.approx(expectile(x[i, j], p[i, j], 0.3), abs=1e-14)
    assert expectile([2.5], [1.0], 0.1) == 2.5
    assert expectile([1.0, 1.0, 1.0], [0.2, 0.3, 0.5], 0.1) == pytest.approx(1.0, abs=1e-15)
    # zero-probability outliers are ignored
    assert expectile([-100.0, 0.0, 1.0, 100.0], [0, 0.5, 0.5, 0], 0.2) == pytest.approx(0.2)
    with pytest.raises(ValueError):
        expectile([0.0, 1.0], [0.5, 0.6], 0.3)
    with pytest.raises(ValueError):
        expectile([0.0, 1.0], [0.5, 0.5], 1.0)


# ------------------------------------------------------ Bellman operators
def _argmin_expectile_loss(x, p, alpha, points=20001, rounds=3):
    """argmin_m sum_j p_j |alpha - 1(x_j < m)| (x_j - m)^2 over a fine grid of [min x, max x],
    refined around the best point ``rounds`` times: no first-order condition, no sorting."""
    x, p = np.asarray(x, np.float64), np.asarray(p, np.float64)
    lo, hi = x.min(), x.max()
    if hi == lo:
        return lo
    for _ in range(rounds):
        m = np.linspace(lo, hi, points)
        u = x[None, :] - m[:, None]
        loss = (p[None, :] * np.abs(alpha - (u < 0)) * u**2).sum(1)
        i = int(np.argmin(loss))
        step = (hi - lo) / (points - 1)
        lo, hi = m[max(i - 1, 0)] - step, m[min(i + 1, points - 1)] + step
    return m[i]


def test_expectile_bellman_is_paper_operator():
    # Eq. (eq:exp_robust): r + gamma * m_alpha over s' of v(s'), v(s') = E_pi Q(s', .) or max.
    P, r = random_mdp(5, 3, seed=11)
    pi = random_policy(5, 3, seed=12)
    Q = np.random.default_rng(13).normal(size=(5, 3))
    for pol, v in [(pi, (pi * Q).sum(1)), (None, Q.max(1))]:
        TQ = expectile_bellman(Q, P, r, 0.9, 0.3, pi=pol)
        for s in range(5):
            for a in range(3):
                assert TQ[s, a] == pytest.approx(r[s, a] + 0.9 * expectile(v, P[s, a], 0.3), abs=1e-14)
                # independently of `expectile`: the minimiser of the expectile loss, by brute force
                m = _argmin_expectile_loss(v, P[s, a], 0.3)
                assert TQ[s, a] == pytest.approx(r[s, a] + 0.9 * m, abs=1e-6)
    # alpha = 1/2 is the ordinary Bellman operator
    assert np.allclose(expectile_bellman(Q, P, r, 0.9, 0.5, pi=pi),
                       r + 0.9 * P @ next_state_values(Q, pi), atol=1e-13)


def test_joint_reading_differs_from_paper_operator():
    # The (s',a')-joint expectile equals the paper's next-state expectile for
    # deterministic policies, and is <= it for alpha <= 1/2 (its dual set is larger).
    P, r = random_mdp(5, 3, seed=21)
    Q = np.random.default_rng(22).normal(size=(5, 3)) * 3
    det = greedy_policy(np.random.default_rng(23).normal(size=(5, 3)))
    sto = random_policy(5, 3, seed=24)
    for a in [0.1, 0.3]:
        assert np.allclose(expectile_bellman(Q, P, r, 0.9, a, pi=det, joint=True),
                           expectile_bellman(Q, P, r, 0.9, a, pi=det), atol=1e-13)
        Tj = expectile_bellman(Q, P, r, 0.9, a, pi=sto, joint=True)
        Ts = expectile_bellman(Q, P, r, 0.9, a, pi=sto)
        assert np.all(Tj <= Ts + 1e-12)
        assert np.max(Ts - Tj) > 1e-2


@pytest.mark.parametrize("S,A", SIZES)
def test_gamma_contraction_sup_norm(S, A):
    # Theorem 3.1; holds for every alpha in (0,1), not only alpha <= 1/2.
    gamma = 0.9
    P, r = random_mdp(S, A, seed=100 + S * 10 + A)
    pi = random_policy(S, A, seed=200 + S)
    rng = np.random.default_rng(300 + S * A)
    worst_random, worst_shift = 0.0, 0.0
    for alpha in [0.05, 0.1, 0.3, 0.5, 0.7, 0.9]:
        for pol in [pi, None]:
            for k in range(150):
                Q1 = rng.normal(size=(S, A)) * rng.choice([0.1, 1.0, 10.0])
                if k % 3 == 0:  # near-worst case: constant shift plus small noise
                    Q2 = Q1 + rng.normal() * 5 + 1e-3 * rng.normal(size=(S, A))
                else:
                    Q2 = rng.normal(size=(S, A)) * rng.choice([0.1, 1.0, 10.0])
                d_in = np.abs(Q1 - Q2).max()
                d_out = np.abs(expectile_bellman(Q1, P, r, gamma, alpha, pol)
                               - expectile_bellman(Q2, P, r, gamma, alpha, pol)).max()
                assert d_out <= gamma * d_in + 1e-12
                if k % 3 == 0:
                    worst_shift = max(worst_shift, d_out / d_in)
                else:
                    worst_random = max(worst_random, d_out / d_in)
    print(f"\nS={S} A={A}: max ratio random pairs {worst_random:.4f}, "
          f"shifted pairs {worst_shift:.6f} (gamma={gamma})")
    assert worst_shift > gamma - 1e-3  # the modulus gamma is attained, the bound is tight


@pytest.mark.parametrize("S,A", SIZES)
def test_value_iteration_converges_to_fixed_point(S, A):
    gamma, tol = 0.9, 1e-10
    P, r = random_mdp(S, A, seed=400 + S * 10 + A)
    pi = random_policy(S, A, seed=500 + S)
    for alpha in [0.1, 0.3, 0.5, 0.9]:
        for pol in [pi, None]:
            Q, n = expectile_value_iteration(P, r, gamma, alpha, pi=pol, tol=tol)
            assert 1 < n < 1000
            assert np.abs(expectile_bellman(Q, P, r, gamma, alpha, pol) - Q).max() < tol
    # alpha = 1/2, fixed policy: the ordinary Q^pi from an exact linear solve
    Q, _ = expectile_value_iteration(P, r, gamma, 0.5, pi=pi, tol=1e-12)
    v = policy_value(P, r, gamma, pi)
    assert np.abs(Q - (r + gamma * P @ v)).max() < 1e-10
    # pessimism is ordered in alpha
    Qs = [expectile_value_iteration(P, r, gamma, a, tol=1e-11)[0] for a in [0.1, 0.3, 0.5]]
    assert np.all(Qs[0] <= Qs[1] + 1e-9) and np.all(Qs[1] <= Qs[2] + 1e-9)


# ---------------------------------------------------------- Theorem 3.2
def test_uncertainty_set_and_lp_basics():
    lo, hi = uncertainty_set_bounds(0.2)
    assert lo == pytest.approx(0.5) and hi == pytest.approx(2.0)
    rng = np.random.default_rng(6)
    x, p = rng.normal(size=5), rng.dirichlet(np.ones(5))
    assert robust_expectation_lp(x, p, 0.5) == pytest.approx(p @ x, abs=1e-12)  # E = {P}
    with pytest.raises(ValueError):
        robust_expectation_lp(x, p, 0.6)  # empty set for alpha > 1/2
    # for alpha > 1/2 the dual is a max over E_{1-alpha}
    assert expectile(x, p, 0.8) == pytest.approx(-robust_expectation_lp(-x, p, 0.2), abs=1e-12)


@pytest.mark.parametrize("S,A", SIZES)
def test_theorem2_single_backup_expectile_equals_robust_lp(S, A):
    P, r = random_mdp(S, A, seed=600 + S * 10 + A)
    rng = np.random.default_rng(700 + S * A)
    worst = 0.0
    for alpha in ROBUST_ALPHAS:
        lo, hi = uncertainty_set_bounds(alpha)
        for _ in range(3):
            v = rng.normal(size=S) * rng.choice([1.0, 10.0])
            for s in range(S):
                for a in range(A):
                    p = P[s, a]
                    m = expectile(v, p, alpha)
                    val, q = robust_expectation_lp(v, p, alpha, return_q=True)
                    vtx = robust_expectation_vertices(v, p, alpha)
                    worst = max(worst, abs(m - val), abs(m - vtx))
                    assert abs(m - val) < THM2_TOL and abs(m - vtx) < THM2_TOL
                    # the LP's q is in E: q << P and max/min density ratio <= (1-a)/a
                    assert np.all(q[p == 0] == 0)
                    dens = q[p > 0] / p[p > 0]
                    assert dens.max() <= (hi / lo) * dens.min() * (1 + 1e-7) + 1e-12
                    # the closed-form minimiser built from the expectile: density prop.
                    # to alpha on {v > m}, 1-alpha on {v <= m}; it is in E and E_Q[v] = m
                    w = np.where(v > m, alpha, 1 - alpha) * p
                    qstar = w / w.sum()
                    assert qstar @ v == pytest.approx(m, abs=1e-10 * max(1, np.abs(v).max()))
                    # and no point of E does better: random feasible Q's
                    u = rng.uniform(lo, hi, size=(50, S)) * p
                    assert np.all((u @ v) / u.sum(1) >= m - 1e-10)
    print(f"\nS={S} A={A}: max |expectile - robust LP/vertex| = {worst:.2e}")


def test_eta_free_normaliser_is_essential_negative_control():
    # With eta pinned to 1 the set is strictly smaller and the value strictly larger
    # for skewed distributions: this is what the Theorem-2 test would catch.
    # Hand case: X in {0,1}, P(X=1)=0.1, alpha=0.1: expectile = 1/82;
    # eta=1: q1 >= sqrt(a/(1-a)) * 0.1 = 1/30 > 1/82.
    x, p = np.array([0.0, 1.0]), np.array([0.9, 0.1])
    assert robust_expectation_lp(x, p, 0.1) == pytest.approx(1 / 82, abs=1e-12)
    assert robust_expectation_lp(x, p, 0.1, free_eta=False) == pytest.approx(1 / 30, abs=1e-12)
    rng = np.random.default_rng(7)
    gaps = []
    for _ in range(100):
        n = int(rng.integers(2, 8))
        x, p = rng.normal(size=n), rng.dirichlet(np.ones(n) * 0.3)
        fixed = robust_expectation_lp(x, p, 0.1, free_eta=False)
        free = robust_expectation_lp(x, p, 0.1)
        assert fixed >= free - 1e-10  # smaller set, larger min
        gaps.append(fixed - expectile(x, p, 0.1))
    assert max(gaps) > 1e-2  # the wrong set really disagrees with the expectile


@pytest.mark.parametrize("S,A", [(3, 2), (5, 3), (8, 2)])
def test_theorem2_fixed_points_expectile_vi_equals_robust_vi(S, A):
    gamma, tol = 0.8, 1e-11
    P, r = random_mdp(S, A, seed=800 + S * 10 + A)
    pi = random_policy(S, A, seed=900 + S)
    worst = 0.0
    for alpha in ROBUST_ALPHAS:
        for pol in [pi, None]:
            Qe, _ = expectile_value_iteration(P, r, gamma, alpha, pi=pol, tol=tol)
            # Started at Qe (the expectile fixed point), robust VI still stops only where
            # |T Q - Q| < tol, so its Q is within tol * gamma / (1 - gamma) of the robust fixed
            # point wherever it starts (contraction); the start only saves the ~100 LP
            # iterations from zero (test_theorem2_unbatched_per_state_action_lp_vi runs those).
            Qr, _ = robust_value_iteration(P, r, gamma, alpha, pi=pol, tol=tol, batched=True, Q0=Qe)
            worst = max(worst, np.abs(Qe - Qr).max())
            assert np.abs(Qe - Qr).max() < THM2_TOL
            # the robust value at alpha < 1/2 is strictly below the nominal one
            if alpha < 0.5:
                Qn, _ = expectile_value_iteration(P, r, gamma, 0.5, pi=pol, tol=tol)
                assert np.all(Qe <= Qn + 1e-9) and np.max(Qn - Qe) > 1e-3
    print(f"\nS={S} A={A}: max |Q_expectile - Q_robust| at fixed points = {worst:.2e}")


def test_theorem2_unbatched_per_state_action_lp_vi():
    # the literal per-(s,a) LP robust VI; also the batched backup matches it
    gamma, alpha = 0.7, 0.2
    P, r = random_mdp(3, 2, seed=31)
    Q = np.random.default_rng(32).normal(size=(3, 2))
    assert np.allclose(robust_bellman(Q, P, r, gamma, alpha),
                       robust_bellman(Q, P, r, gamma, alpha, batched=True), atol=1e-12)
    Qr, _ = robust_value_iteration(P, r, gamma, alpha, tol=1e-10)
    Qe, _ = expectile_value_iteration(P, r, gamma, alpha, tol=1e-10)
    assert np.abs(Qe - Qr).max() < THM2_TOL


@pytest.mark.parametrize("S,A", [(3, 2), (5, 3)])
def test_theorem2_min_over_kernels_in_E(S, A):
    # v^pi_alpha = min_{Q in E} v^{pi,Q}: (i) the LP's worst-case kernel attains it
    # (exact linear solve), (ii) no random kernel from E does better.
    # v*_alpha = max_pi min_Q v^{pi,Q}: the greedy policy attains it, random ones don't beat it.
    gamma = 0.8
    P, r = random_mdp(S, A, seed=1000 + S)
    pi = random_policy(S, A, seed=1100 + S)
    rng = np.random.default_rng(1200 + S)
    for alpha in [0.1, 0.3]:
        lo, hi = uncertainty_set_bounds(alpha)
        Qa, _ = expectile_value_iteration(P, r, gamma, alpha, pi=pi, tol=1e-12)
        v_alpha = (pi * Qa).sum(1)
        worst_kernel = np.array([[robust_expectation_lp(v_alpha, P[s, a], alpha, return_q=True)[1]
                                  for a in range(A)] for s in range(S)])
        assert np.abs(policy_value(worst_kernel, r, gamma, pi) - v_alpha).max() < THM2_TOL
        for _ in range(100):
            u = rng.uniform(lo, hi, size=P.shape) * P
            if rng.random() < 0.5:
                u = np.where(rng.random(P.shape) < 0.5, lo, hi) * P  # vertices of E
            K = u / u.sum(-1, keepdims=True)
            assert np.all(policy_value(K, r, gamma, pi) >= v_alpha - 1e-9)
        Qs, _ = expectile_value_iteration(P, r, gamma, alpha, tol=1e-12)
        v_star = Qs.max(1)
        g = greedy_policy(Qs)
        Qg, _ = expectile_value_iteration(P, r, gamma, alpha, pi=g, tol=1e-12)
        assert np.abs((g * Qg).sum(1) - v_star).max() < 1e-9
        for k in range(20):
            Qp, _ = expectile_value_iteration(P, r, gamma, alpha, pi=random_policy(S, A, k),
                                              tol=1e-11)
            assert np.all((random_policy(S, A, k) * Qp).sum(1) <= v_star + 1e-9)
