r"""Exact tabular math for the expectile Bellman operator and its robust dual.

Everything here is plain NumPy/SciPy (no JAX): finite MDPs given as arrays
``P[s, a, s']`` (transition kernel, rows sum to one), ``r[s, a]`` and a discount
``gamma``; policies are stochastic matrices ``pi[s, a]``; Q-functions are arrays
``Q[s, a]``.  Equation numbers refer to the paper
*Bootstrapping Expectiles in Reinforcement Learning*:

* Sec. 2.3 (label ``exextile``): the expectile
  :math:`m_\alpha(X) = \arg\min_m E[L_2^\alpha(X - m)]` with
  :math:`L_2^\alpha(u) = \alpha u_+^2 + (1-\alpha) u_-^2`, and its dual
  ("uncertainty set") form :math:`m_\alpha(X) = \min_{Q\in\mathcal E} E_Q[X]`,

  .. math:: \mathcal E = \{Q \ll P : \exists\eta>0,\
            \eta\sqrt{\alpha/(1-\alpha)} \le dQ/dP \le \eta\sqrt{(1-\alpha)/\alpha}\}.

* Sec. 3.1, Eq. (``eq:exp_robust``): the expectile Bellman operator
  :math:`(T_\alpha q)(s,a) = r(s,a) + \gamma\, m_\alpha(V_{sa})` where
  :math:`V_{sa}` is the random variable equal to :math:`v(s')` with probability
  :math:`P_{sa}(s')`.  **The expectile is taken over the next-STATE value only**
  (``v(s') = sum_a' pi(a'|s') q(s', a')`` for :math:`T^\pi_\alpha`,
  ``v(s') = max_a' q(s', a')`` for :math:`T^*_\alpha`, the displayed operators
  right before Theorem 3.1), not over the joint law of :math:`(s', a')`.
  :func:`expectile_bellman` implements exactly that; ``joint=True`` gives the
  other reading (expectile over :math:`(s',a') \sim P_{sa}\otimes\pi`, which is
  what a sampled TD loss with a *stochastic* policy would estimate) for
  comparison only -- it coincides with the paper's operator for deterministic
  policies and is otherwise (weakly) more pessimistic for alpha <= 1/2.
* Theorem 3.1 (proof in App. A): :math:`T^\pi_\alpha, T^*_\alpha` are
  :math:`\gamma`-contractions in the sup norm.
* Theorem 3.2 (App. A, Theorem ``appendix:link_robust_sensitive``): the
  expectile value equals the robust value over the (s,a)-rectangular set
  :math:`\mathcal E`: :math:`v^\pi_\alpha = \min_{Q\in\mathcal E} v^{\pi,Q}`,
  :math:`v^*_\alpha = \max_\pi\min_{Q\in\mathcal E} v^{\pi,Q}`.

Findings of the numerical check (see ``tests/test_theory.py`` and
``notebooks/theory.ipynb``)
------------------------------------------------------------------------------
1. **Theorem 3.2 holds exactly as stated, for 0 < alpha <= 1/2.**  The exact
   expectile (:func:`expectile`, from the first-order condition) and the robust
   value computed independently as a linear program over :math:`\mathcal E`
   (:func:`robust_expectation_lp`) agree to ~1e-12 for single backups, and the
   fixed points of expectile value iteration and robust value iteration agree to
   ~1e-10 (limited only by the VI tolerance), for evaluation and for control.
   A third, LP-free computation (:func:`robust_expectation_vertices`, brute
   force over the vertices of the box of un-normalised densities) agrees too.
   The reason is that the paper's set with a *free* normaliser eta is exactly
   Delbaen's set :math:`\{\varphi = dQ/dP : \operatorname{ess\,sup}\varphi \le
   \tfrac{1-\alpha}{\alpha}\operatorname{ess\,inf}\varphi\}`; the minimiser is
   the density proportional to ``alpha`` on ``{X > m}`` and ``1-alpha`` on
   ``{X < m}``, whose mean-zero condition *is* the expectile's first-order
   condition.
2. **The free normaliser eta is essential.**  Fixing ``eta = 1`` (bounds
   ``sqrt(alpha/(1-alpha)) <= dQ/dP <= sqrt((1-alpha)/alpha)``) gives a strictly
   smaller set and a strictly *larger* (less pessimistic) value for skewed
   distributions (``free_eta=False``; the tests check this gap is real).
3. Harmless typos in the paper: the appendix's penalty ``D(P, Q)`` bounds
   ``P(s)/Q(s)`` instead of ``Q(s)/P(s)`` -- because the two bounds are
   reciprocal and eta is free this describes the same set; at alpha = 1/2 the
   set is the singleton ``{P}`` (the paper says "null set"); Theorem 3.2 writes
   :math:`v^\pi_{\mathcal E}` for the optimal robust value.
4. For alpha > 1/2 the set is empty (lower bound > upper bound) and the identity
   becomes ``m_alpha(X) = max_{Q in E_{1-alpha}} E_Q[X]``; the LP routines here
   refuse alpha > 1/2.  Contrary to the remark after Theorem 3.2, the expectile
   Bellman operator **is** a gamma-contraction for every alpha in (0, 1): the
   App. A proof uses only monotonicity and translation invariance of the
   expectile, which hold for all alpha (superadditivity, the only alpha <= 1/2
   property listed, is never used).  The tests measure this for alpha = 0.7, 0.9.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy import sparse
from scipy.optimize import linprog

__all__ = [
    "expectile",
    "expectile_foc",
    "next_state_values",
    "expectile_bellman",
    "expectile_bellman_pi",
    "expectile_bellman_opt",
    "expectile_value_iteration",
    "uncertainty_set_bounds",
    "robust_expectation_lp",
    "robust_expectation_vertices",
    "robust_bellman",
    "robust_value_iteration",
    "policy_value",
    "greedy_policy",
    "random_mdp",
    "random_policy",
]

_LP_OPTIONS = {
    "primal_feasibility_tolerance": 1e-10,
    "dual_feasibility_tolerance": 1e-10,
}


def _check_alpha(alpha: float, upper_half: bool = False) -> float:
    alpha = float(alpha)
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    if upper_half and alpha > 0.5:
        raise ValueError(
            "the expectile uncertainty set (Sec. 2.3) is empty for alpha > 1/2 "
            "(lower density bound exceeds the upper one); for alpha > 1/2 use "
            "m_alpha(X) = max over E_{1-alpha}, i.e. -robust(-X, 1-alpha)"
        )
    return alpha


def _as_dist(values, probs):
    x = np.asarray(values, dtype=float)
    p = np.asarray(probs, dtype=float)
    x, p = np.broadcast_arrays(x, p)
    if x.ndim == 0:
        raise ValueError("values/probs need a trailing support axis")
    if np.any(p < 0):
        raise ValueError("probabilities must be non-negative")
    tot = p.sum(axis=-1, keepdims=True)
    if np.any(np.abs(tot - 1.0) > 1e-8):
        raise ValueError("probabilities must sum to one along the last axis")
    return x, p / tot


# --------------------------------------------------------------------------
# Expectiles (Sec. 2.3)
# --------------------------------------------------------------------------
def expectile_foc(m, values, probs, alpha):
    r"""First-order condition of the expectile, Sec. 2.3.

    Returns :math:`g(m) = \alpha E[(X-m)_+] - (1-\alpha) E[(m-X)_+]`, which is
    ``-1/2`` times the derivative of :math:`E[L_2^\alpha(X-m)]` in ``m``; the
    expectile is its unique root.  ``m`` broadcasts against ``values[..., 0]``.
    """
    x, p = _as_dist(values, probs)
    alpha = _check_alpha(alpha)
    d = x - np.asarray(m, dtype=float)[..., None]
    return alpha * np.sum(p * np.maximum(d, 0.0), -1) - (1 - alpha) * np.sum(
        p * np.maximum(-d, 0.0), -1
    )


def expectile(values, probs, alpha):
    r"""Exact :math:`\alpha`-expectile of discrete distributions (Sec. 2.3).

    ``values`` and ``probs`` broadcast to shape ``(..., n)``; the last axis is
    the support.  Returns an array of shape ``(...)``.

    The first-order condition :math:`g(m) = \alpha E[(X-m)_+] -
    (1-\alpha)E[(m-X)_+] = 0` is continuous, piecewise linear and
    non-increasing in ``m`` (strictly decreasing where it matters).  Sorting the
    support :math:`x_{(1)}\le\dots\le x_{(n)}` and evaluating ``g`` at every
    support point with cumulative sums gives the segment
    :math:`[x_{(k)}, x_{(k+1)}]` where ``g`` changes sign; on it
    :math:`g(m) = \alpha(S^{hi}_k - m P^{hi}_k) - (1-\alpha)(m P^{lo}_k - S^{lo}_k)`
    so the root is the asymmetrically weighted mean

    .. math:: m = \frac{\alpha S^{hi}_k + (1-\alpha) S^{lo}_k}
                       {\alpha P^{hi}_k + (1-\alpha) P^{lo}_k}.

    No iterative optimisation is involved; cost is one sort per distribution.
    """
    x, p = _as_dist(values, probs)
    alpha = _check_alpha(alpha)
    order = np.argsort(x, axis=-1, kind="stable")
    xs = np.take_along_axis(x, order, -1)
    ps = np.take_along_axis(p, order, -1)
    p_lo = np.cumsum(ps, -1)  # mass of {i <= k}
    s_lo = np.cumsum(ps * xs, -1)
    p_hi = np.maximum(p_lo[..., -1:] - p_lo, 0.0)  # mass of {i > k}
    s_hi = s_lo[..., -1:] - s_lo
    g_at = alpha * (s_hi - xs * p_hi) - (1 - alpha) * (xs * p_lo - s_lo)
    n = xs.shape[-1]
    # g is non-increasing; k = last sorted index with g(x_(k)) >= 0.
    k = np.clip(np.sum(g_at >= 0.0, axis=-1) - 1, 0, n - 1)[..., None]
    take = lambda a: np.take_along_axis(a, k, -1)[..., 0]  # noqa: E731
    num = alpha * take(s_hi) + (1 - alpha) * take(s_lo)
    den = alpha * take(p_hi) + (1 - alpha) * take(p_lo)
    m = num / den
    lo = take(xs)
    hi = np.take_along_axis(xs, np.minimum(k + 1, n - 1), -1)[..., 0]
    return np.clip(m, lo, hi)


# --------------------------------------------------------------------------
# Expectile Bellman operators (Sec. 3.1)
# --------------------------------------------------------------------------
def next_state_values(Q, pi=None):
    """``v(s') = sum_a' pi(a'|s') Q(s', a')``, or ``max_a' Q(s', a')`` if ``pi`` is None."""
    Q = np.asarray(Q, dtype=float)
    if pi is None:
        return Q.max(axis=1)
    return np.sum(np.asarray(pi, dtype=float) * Q, axis=1)


def expectile_bellman(Q, P, r, gamma, alpha, pi=None, joint=False):
    r"""Expectile Bellman operator on Q-functions, Eq. (``eq:exp_robust``), Sec. 3.1.

    .. math:: (T_\alpha Q)(s,a) = r(s,a) + \gamma\, m_\alpha(P_{sa}, v_Q),

    where the expectile is over ``s' ~ P(.|s,a)`` of the next-state value
    ``v_Q(s')`` (see :func:`next_state_values`): with ``pi`` this is
    :math:`T^\pi_\alpha` and with ``pi=None`` it is :math:`T^*_\alpha` (the
    operators displayed before Theorem 3.1, written on Q instead of v).

    ``joint=True`` (needs ``pi``) instead takes the expectile over the joint law
    ``(s', a') ~ P(.|s,a) pi(.|s')`` of ``Q(s', a')`` -- NOT the paper's operator,
    provided for comparison.
    """
    Q = np.asarray(Q, dtype=float)
    P = np.asarray(P, dtype=float)
    r = np.asarray(r, dtype=float)
    S, A = r.shape
    if joint:
        if pi is None:
            raise ValueError("joint=True needs a policy")
        pi = np.asarray(pi, dtype=float)
        probs = (P[:, :, :, None] * pi[None, None]).reshape(S, A, S * A)
        vals = np.broadcast_to(Q.reshape(1, 1, S * A), probs.shape)
        return r + gamma * expectile(vals, probs, alpha)
    v = next_state_values(Q, pi)
    return r + gamma * expectile(np.broadcast_to(v, P.shape), P, alpha)


def expectile_bellman_pi(Q, P, r, gamma, pi, alpha, joint=False):
    r""":math:`T^\pi_\alpha` (Sec. 3.1, before Theorem 3.1); see :func:`expectile_bellman`."""
    return expectile_bellman(Q, P, r, gamma, alpha, pi=pi, joint=joint)


def expectile_bellman_opt(Q, P, r, gamma, alpha):
    r""":math:`T^*_\alpha` (Sec. 3.1, before Theorem 3.1); see :func:`expectile_bellman`."""
    return expectile_bellman(Q, P, r, gamma, alpha, pi=None)


def _iterate(op, Q0, tol, max_iter, name):
    Q = Q0
    for it in range(1, max_iter + 1):
        Qn = op(Q)
        if np.max(np.abs(Qn - Q)) < tol:
            return Qn, it
        Q = Qn
    raise RuntimeError(f"{name} did not reach tol={tol} in {max_iter} iterations")


def expectile_value_iteration(P, r, gamma, alpha, pi=None, tol=1e-10, max_iter=100_000,
                              Q0=None, joint=False):
    r"""Iterate :math:`T^\pi_\alpha` (or :math:`T^*_\alpha` if ``pi`` is None).

    Theorem 3.1 (gamma-contraction) guarantees convergence to the fixed point
    :math:`q^\pi_\alpha` / :math:`q^*_\alpha` (Sec. 3.1).  Stops at the first
    iterate whose sup-norm change is below ``tol`` (so the returned ``Q`` is
    within ``tol * gamma / (1 - gamma)`` of the fixed point) and returns
    ``(Q, n_iterations)``.
    """
    r = np.asarray(r, dtype=float)
    Q0 = np.zeros_like(r) if Q0 is None else np.asarray(Q0, dtype=float)
    op = lambda Q: expectile_bellman(Q, P, r, gamma, alpha, pi=pi, joint=joint)  # noqa: E731
    return _iterate(op, Q0, tol, max_iter, "expectile value iteration")


# --------------------------------------------------------------------------
# Robust side: the uncertainty set E (Sec. 2.3) as linear programs
# --------------------------------------------------------------------------
def uncertainty_set_bounds(alpha):
    r"""Density-ratio bounds of :math:`\mathcal E` (Sec. 2.3):
    ``(sqrt(alpha/(1-alpha)), sqrt((1-alpha)/alpha))``, each multiplied by eta."""
    alpha = _check_alpha(alpha)
    return np.sqrt(alpha / (1 - alpha)), np.sqrt((1 - alpha) / alpha)


def robust_expectation_lp(target, probs, alpha, *, free_eta=True, return_q=False):
    r""":math:`\min_{Q\in\mathcal E(P)} E_Q[\text{target}]` as a linear program.

    Independent of :func:`expectile`.  Variables ``(q_1..q_n, eta)``::

        minimise   sum_i q_i * target_i
        subject to q_i - hi * eta * p_i <= 0        (dQ/dP <= sqrt((1-a)/a) eta)
                   lo * eta * p_i - q_i <= 0        (dQ/dP >= sqrt(a/(1-a)) eta)
                   sum_i q_i = 1,  q >= 0, eta >= 0

    (Sec. 2.3 set; q_i = 0 wherever p_i = 0, i.e. Q << P.)  With
    ``free_eta=False`` eta is pinned to 1 -- a *different*, smaller set, used as
    a negative control.  Solved with HiGHS dual simplex at tight tolerances
    after mapping the target affinely to [0, 1] (exact, since sum q = 1).
    Returns the value, or ``(value, q)`` if ``return_q``.  Requires alpha <= 1/2.
    """
    alpha = _check_alpha(alpha, upper_half=True)
    x = np.asarray(target, dtype=float).ravel()
    p = np.asarray(probs, dtype=float).ravel()
    if x.shape != p.shape or np.any(p < 0) or abs(p.sum() - 1) > 1e-8:
        raise ValueError("target and probs must be 1-D of equal length, probs a distribution")
    n = x.size
    lo, hi = uncertainty_set_bounds(alpha)
    x_min, span = x.min(), x.max() - x.min()
    if span == 0.0:
        return (x_min, p.copy()) if return_q else x_min
    c = np.r_[(x - x_min) / span, 0.0]
    eye = np.eye(n)
    A_ub = np.block([[eye, -hi * p[:, None]], [-eye, lo * p[:, None]]])
    A_eq = np.r_[np.ones(n), 0.0][None]
    bounds = [(0, None)] * n + ([(0, None)] if free_eta else [(1.0, 1.0)])
    res = linprog(c, A_ub=A_ub, b_ub=np.zeros(2 * n), A_eq=A_eq, b_eq=[1.0],
                  bounds=bounds, method="highs-ds", options=_LP_OPTIONS)
    if res.status != 0:
        raise RuntimeError(f"robust LP failed: {res.message}")
    q = np.maximum(res.x[:n], 0.0)
    q /= q.sum()
    value = float(q @ x)
    return (value, q) if return_q else value


def robust_expectation_vertices(target, probs, alpha):
    r"""Brute-force :math:`\min_{Q\in\mathcal E(P)} E_Q[\text{target}]` (no LP, no expectile).

    :math:`Q\in\mathcal E` iff ``q = u / sum(u)`` for an un-normalised measure
    ``u`` in the box ``lo * p_i <= u_i <= hi * p_i`` (take ``u = q / eta``).  The
    objective ``sum(u x) / sum(u)`` is linear-fractional with a positive
    denominator, so its minimum over the box is attained at a vertex
    ``u_i in {lo p_i, hi p_i}``; this enumerates all ``2^n`` vertices (n <= 16).
    """
    alpha = _check_alpha(alpha, upper_half=True)
    x = np.asarray(target, dtype=float).ravel()
    p = np.asarray(probs, dtype=float).ravel()
    if x.size > 16:
        raise ValueError("vertex enumeration limited to 16 support points")
    lo, hi = uncertainty_set_bounds(alpha)
    corners = np.array(list(itertools.product((lo, hi), repeat=x.size)))  # (2^n, n)
    u = corners * p
    return float(np.min((u @ x) / u.sum(axis=1)))


def _robust_backup_batched(v, P, alpha):
    """All (s,a) inner LPs of one backup stacked block-diagonally in ONE linprog call.

    The blocks share no variables or constraints, so this is exactly the
    collection of per-(s,a) LPs of :func:`robust_expectation_lp`, only cheaper
    to dispatch.  Returns ``min_{q in E(P_sa)} E_q[v]`` with shape ``(S, A)``.
    """
    S, A, Sn = P.shape
    lo, hi = uncertainty_set_bounds(alpha)
    B, w = S * A, Sn + 1  # blocks, variables per block (q_1..q_S, eta)
    p = P.reshape(B, Sn)
    x_min, span = v.min(), v.max() - v.min()
    if span == 0.0:
        return np.full((S, A), x_min)
    xs = (v - x_min) / span
    c = np.zeros((B, w))
    c[:, :Sn] = xs
    rows, cols, vals = [], [], []
    base = np.arange(B)[:, None] * w
    ridx = np.arange(B * Sn).reshape(B, Sn)
    qcol = base + np.arange(Sn)[None]
    ecol = np.broadcast_to(base + Sn, (B, Sn))
    # q - hi*p*eta <= 0  (rows 0..B*Sn-1);  lo*p*eta - q <= 0 (next B*Sn rows)
    for off, sq, se in ((0, 1.0, -hi), (B * Sn, -1.0, lo)):
        rows += [ridx + off, ridx + off]
        cols += [qcol, ecol]
        vals += [np.full((B, Sn), sq), se * p]
    A_ub = sparse.csr_matrix(
        (np.concatenate([a.ravel() for a in vals]),
         (np.concatenate([a.ravel() for a in rows]), np.concatenate([a.ravel() for a in cols]))),
        shape=(2 * B * Sn, B * w))
    A_eq = sparse.csr_matrix(
        (np.ones(B * Sn), (np.repeat(np.arange(B), Sn), qcol.ravel())), shape=(B, B * w))
    res = linprog(c.ravel(), A_ub=A_ub, b_ub=np.zeros(2 * B * Sn), A_eq=A_eq,
                  b_eq=np.ones(B), bounds=(0, None), method="highs-ds", options=_LP_OPTIONS)
    if res.status != 0:
        raise RuntimeError(f"batched robust LP failed: {res.message}")
    q = np.maximum(res.x.reshape(B, w)[:, :Sn], 0.0)
    q /= q.sum(axis=1, keepdims=True)
    return (q @ v).reshape(S, A)


def robust_bellman(Q, P, r, gamma, alpha, pi=None, batched=False):
    r"""Robust Bellman operator over the (s,a)-rectangular expectile set (Sec. 2.2 / 2.3).

    .. math:: (T^\pi_{\mathcal E} Q)(s,a) = r(s,a) + \gamma
              \min_{q\in\mathcal E(P_{sa})} E_{s'\sim q}[v_Q(s')],

    with ``v_Q`` as in :func:`next_state_values` (``pi=None``: robust optimal
    operator; for rectangular sets the max over pi of Sec. 2.2 reduces to a max
    over actions).  Each inner minimum is the LP of :func:`robust_expectation_lp`
    -- never the expectile.  ``batched=True`` solves the S*A independent LPs of a
    backup as one block-diagonal LP (same numbers, faster).
    """
    Q = np.asarray(Q, dtype=float)
    P = np.asarray(P, dtype=float)
    r = np.asarray(r, dtype=float)
    _check_alpha(alpha, upper_half=True)
    v = next_state_values(Q, pi)
    if batched:
        inner = _robust_backup_batched(v, P, alpha)
    else:
        S, A = r.shape
        inner = np.array([[robust_expectation_lp(v, P[s, a], alpha) for a in range(A)]
                          for s in range(S)])
    return r + gamma * inner


def robust_value_iteration(P, r, gamma, alpha, pi=None, tol=1e-10, max_iter=100_000,
                           Q0=None, batched=False):
    r"""Robust value iteration with the inner LP (Sec. 2.2, [Iyengar 2005, Thm 3.2]).

    Converges to the robust Q-function whose state values are
    :math:`v^\pi_{\mathcal E} = \min_{Q\in\mathcal E} v^{\pi,Q}` (``pi`` given) or
    :math:`\max_\pi\min_{Q\in\mathcal E} v^{\pi,Q}` (``pi=None``), the right-hand
    sides of Theorem 3.2.  Returns ``(Q, n_iterations)``.
    """
    r = np.asarray(r, dtype=float)
    Q0 = np.zeros_like(r) if Q0 is None else np.asarray(Q0, dtype=float)
    op = lambda Q: robust_bellman(Q, P, r, gamma, alpha, pi=pi, batched=batched)  # noqa: E731
    return _iterate(op, Q0, tol, max_iter, "robust value iteration")


# --------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------
def policy_value(P, r, gamma, pi):
    r"""Exact risk-neutral :math:`v^{\pi,P}` by a linear solve (Sec. 2.1):
    ``v = (I - gamma P_pi)^{-1} r_pi``.  Use with any kernel, e.g. one from
    :math:`\mathcal E`, to evaluate :math:`v^{\pi,Q}` in Theorem 3.2."""
    P = np.asarray(P, dtype=float)
    pi = np.asarray(pi, dtype=float)
    P_pi = np.einsum("sa,sat->st", pi, P)
    r_pi = np.sum(pi * np.asarray(r, dtype=float), axis=1)
    return np.linalg.solve(np.eye(P.shape[0]) - gamma * P_pi, r_pi)


def greedy_policy(Q):
    """Deterministic greedy policy ``pi[s, argmax_a Q[s, a]] = 1``."""
    Q = np.asarray(Q, dtype=float)
    pi = np.zeros_like(Q)
    pi[np.arange(Q.shape[0]), Q.argmax(axis=1)] = 1.0
    return pi


def random_mdp(n_states, n_actions, seed=0, sparsity=0.3):
    """Seeded random finite MDP ``(P[s,a,s'], r[s,a])`` with rewards in [0, 1].

    Each transition row zeroes roughly a ``sparsity`` fraction of next states
    (keeping at least one), so the supports of ``P(.|s,a)`` differ.
    """
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(n_states), size=(n_states, n_actions))
    mask = rng.random(P.shape) < sparsity
    keep = rng.integers(n_states, size=(n_states, n_actions))
    mask[np.arange(n_states)[:, None], np.arange(n_actions)[None], keep] = False
    P = np.where(mask, 0.0, P)
    P /= P.sum(axis=-1, keepdims=True)
    r = rng.random((n_states, n_actions))
    return P, r


def random_policy(n_states, n_actions, seed=0):
    """Seeded random stochastic policy ``pi[s, a]``."""
    rng = np.random.default_rng(seed)
    return rng.dirichlet(np.ones(n_actions), size=n_states)
