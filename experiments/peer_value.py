"""The value-estimation bias of both sides' final policies on the same states (peer_sb3's cross step).

For every final policy of ``experiments/peer_sb3.py`` (SB3's saved actor and critics, the engine
run folder's params/*.msgpack), its OWN critics are scored along the deterministic MJX episodes of
the cross step's nominal MJX cells (the same reset states, ``split(key(CROSS_SEED), episodes)``
at the env's reference): ``expectjax.evaluation.core``'s diagnostic (``make_evaluator(...,
value_fn=..., gamma=...)``, ``summarize_value``), Q(s, mu(s)) of critic 0 (TD3's Q1, the critic
the actor maximises) and the minimum over critics, against the discounted return that followed,
over the visited states; states whose discounted return the time limit cuts within the discount
horizon are left out (HalfCheetah never terminates: only its first 1000 - 459 states of each
episode count at gamma 0.99). SAC's critics are soft Q-functions on both sides (they count the
entropy bonus the evaluation's return does not), so their bias includes that bonus.

Both sides in one layout: SB3's ``critic_seed<k>.npz`` (``peer_sb3.sb3_critic_weights``:
``Q{j}_W{i}`` (in, out), ``Q{j}_b{i}``, the input concat[obs, action in [-1, 1]]) and the engine's
``critic`` parameter tree (n_critics sets stacked on axis 0, :func:`flax_critic_weights`), both
computed by ``peer_sb3.mlp_critics``. The critic counts differ by method (twin: 2, ``_single``:
1); a policy with fewer critics than another of the same network sizes gets its critic 0
repeated (:func:`pad_critics`: critic 0 and the minimum are unchanged), so every policy of the
same sizes plays in ONE vmapped program (one MJX compile), as ``peer_sb3.mjx_scores`` does for
the returns. The returns of these episodes are the nominal MJX cells' returns (the same actor,
states and steps), kept in each row to show it.

cross.json gets the rows under ``value_rows`` (older cross.json files have none; the report's
table, :func:`value_table`, is written only where there are rows).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

SCORER = "peer_value.value_scores (expectjax.evaluation.core.make_evaluator with value_fn)"


def _peer():
    """The peer comparison's names this module uses, from its layers (never from the shell)."""
    from types import SimpleNamespace

    from experiments import peer_runner, peer_settings, peer_stats, peer_weights

    return SimpleNamespace(mlp_actor=peer_weights.mlp_actor, mlp_critics=peer_weights.mlp_critics,
                           gym_id=peer_settings.gym_id, ENGINES=peer_settings.ENGINES,
                           CROSS_SEED=peer_runner.CROSS_SEED, mean_se=peer_stats.mean_se,
                           welch=peer_stats.welch, bootstrap_diff=peer_stats.bootstrap_diff)


# --------------------------------------------------------------------------- weights
def flax_critic_weights(critic_params) -> Dict[str, np.ndarray]:
    """The engine's critics (``networks.init_critics``: n_critics parameter sets of
    ``networks.Critic`` stacked on axis 0) in the layout of ``peer_sb3.sb3_critic_weights``:
    ``Q{j}_W{i}``, ``Q{j}_b{i}`` of critic j, the body's Dense layers in order then the output
    layer ``Dense_0`` (one head: an n-head critic is refused)."""
    p = critic_params["params"] if "params" in critic_params else critic_params
    body = p["_Body_0"]
    layers = [body[f"Dense_{i}"] for i in range(len(body))] + [p["Dense_0"]]
    kernel = np.asarray(p["Dense_0"]["kernel"])
    if kernel.ndim != 3 or kernel.shape[-1] != 1:
        raise ValueError(f"expected stacked one-head critics (C, hidden, 1); got an output kernel {kernel.shape}")
    out = {}
    for j in range(kernel.shape[0]):
        for i, d in enumerate(layers):
            out[f"Q{j}_W{i}"] = np.asarray(d["kernel"][j], np.float32)
            out[f"Q{j}_b{i}"] = np.asarray(d["bias"][j], np.float32)
    return out


def n_critics(weights: Dict[str, np.ndarray]) -> int:
    return len({k.split("_")[0] for k in weights})


def pad_critics(weights: Dict[str, np.ndarray], n: int) -> Dict[str, np.ndarray]:
    """``weights`` with critic 0 repeated up to ``n`` critics: Q of critic 0 and the minimum over
    critics are those of the original (the minimum of {Q0, ..., Q_{C-1}, Q0, ...} is theirs)."""
    c = n_critics(weights)
    if c > n:
        raise ValueError(f"{c} critics do not pad to {n}")
    out = dict(weights)
    for j in range(c, n):
        out.update({f"Q{j}_{k.split('_', 1)[1]}": v for k, v in weights.items() if k.startswith("Q0_")})
    return out


def engine_critics(folder: Path) -> Dict[int, Dict[str, np.ndarray]]:
    """{seed: critic weights} of every run's final critics of an engine run folder (params/*.msgpack's
    ``critic``; {} for a run saved without critics)."""
    from flax import serialization

    from expectjax.layout import RunFolder

    rf = RunFolder(folder)
    out = {}
    for r in rf.read_runs():
        d = serialization.msgpack_restore(rf.params(r["index"], r["name"]).read_bytes())
        if d.get("critic"):
            out[r["seed"]] = flax_critic_weights(d["critic"])
    return out


def sb3_critics(folder: Path, seed: int) -> Optional[Dict[str, np.ndarray]]:
    """SB3's saved critics of ``seed`` (``critic_seed<k>.npz``), None where the run saved none."""
    path = Path(folder) / f"critic_seed{seed}.npz"
    return dict(np.load(path)) if path.exists() else None


# --------------------------------------------------------------------------- scoring
def mlp_value_fn():
    """``value_fn(critic_w, actor_w, obs, omega, head) -> (q_first, q_min)`` for
    ``make_evaluator``: the saved critics (``peer_sb3.mlp_critics``) at the saved actor's
    deterministic action (``peer_sb3.mlp_actor``; in [-1, 1], the critics' action space and the
    control range of every env compared), one observation."""
    import jax.numpy as jnp

    p = _peer()

    def value(critic_w, actor_w, obs, omega, head):
        q = p.mlp_critics(critic_w, jnp)(obs, p.mlp_actor(actor_w, jnp)(obs))  # (C,)
        return q[0], jnp.min(q)

    return value


def value_scores(policies: Sequence[tuple], episodes: int, seed: int, env: str, gamma: float):
    """``(returns (P, episodes), stats (P, F, episodes))`` of P policies ``(actor_w, critic_w)``
    of the same network sizes and critic count, all in one vmapped program on MJX ``env`` at its
    reference, from the reset keys ``split(key(seed), episodes)`` (``peer_sb3.mjx_scores``'
    episodes); stats are ``VALUE_STATS`` at discount ``gamma``."""
    import jax
    import jax.numpy as jnp

    from expectjax import config as config_lib
    from expectjax.envs.registry import make_env
    from expectjax.evaluation import core

    p = _peer()
    p.gym_id(env)
    e = make_env(config_lib.make(env=env))
    act = lambda w, obs, head: p.mlp_actor(w, jnp)(obs)  # noqa: E731
    ev = core.make_evaluator(e, act, value_fn=mlp_value_fn(), gamma=gamma)
    stack = lambda ws: {k: jnp.stack([jnp.asarray(w[k]) for w in ws]) for k in ws[0]}  # noqa: E731
    params = (stack([a for a, _ in policies]), stack([c for _, c in policies]))
    ref = jnp.asarray(e.uset.reference, jnp.float32).reshape(1, -1)
    heads = jnp.zeros((len(policies),), jnp.int32)
    rets, stats = ev.returns_runs(params, heads, ref, jax.random.key(seed), episodes=episodes, chunk_size=episodes)
    return np.asarray(rets)[:, 0, :], np.asarray(stats)[:, :, 0, :], ev.episode_length


def _shapes(w: Dict[str, np.ndarray]) -> tuple:
    return tuple(sorted((k, tuple(np.shape(v))) for k, v in w.items()))


def cross_value_rows(root: Path, policies: Sequence[tuple], episodes: int, env: str, gamma: float,
                     old: Sequence[Dict[str, Any]] = (), rescore: bool = False) -> tuple:
    """cross.json's ``value_rows`` for ``policies`` (peer_sb3.cmd_cross's ``(algo, trained_on,
    seed, actor weights)``), each with its own critics (SB3: ``sb3/<algo>/critic_seed<k>.npz``;
    the engine: ``expectjax/<algo>/params``), merged into ``old`` (a policy scored again replaces
    its row; one ``old`` has is skipped unless ``rescore``). Returns ``(rows, n_scored)``; a
    policy without saved critics is left out (a line on stderr)."""
    from expectjax.evaluation.core import summarize_value

    p = _peer()
    root = Path(root)
    key = lambda r: (r["algo"], r["trained_on"], r["seed"])  # noqa: E731
    have = set() if rescore else {key(r) for r in old}
    todo, eng = [], {}
    for algo, tr, seed, actor_w in policies:
        if (algo, tr, seed) in have:
            continue
        if tr == "sb3":
            critic_w = sb3_critics(root / "sb3" / algo, seed)
        else:
            if algo not in eng:
                eng[algo] = engine_critics(root / "expectjax" / algo)
            critic_w = eng[algo].get(seed)
        if critic_w is None:
            print(f"cross: no saved critics for {algo} {tr} seed {seed}: no value row", file=sys.stderr)
            continue
        todo.append((algo, tr, seed, actor_w, critic_w))
    n_max = max([n_critics(t[4]) for t in todo], default=0)
    groups: Dict[tuple, List[tuple]] = {}  # one program per network sizes (critics padded to n_max)
    for t in todo:
        groups.setdefault((_shapes(t[3]), _shapes(pad_critics(t[4], n_max))), []).append(t)
    rows, t0 = [], time.time()
    for group in groups.values():
        rets, stats, T = value_scores([(t[3], pad_critics(t[4], n_max)) for t in group], episodes,
                                      p.CROSS_SEED, env, gamma)
        for (algo, tr, seed, _, critic_w), r, st in zip(group, rets, stats):
            rows.append({"algo": algo, "trained_on": tr, "seed": seed, "scored_on": "mjx", "scorer": SCORER,
                         "critics": n_critics(critic_w), "mean": float(r.mean()), "returns": r.tolist(),
                         "value_bias": summarize_value(st, gamma, T, algo)})
    if rows:
        print(f"cross: value rows of {len(rows)} policies in {len(groups)} program(s), {time.time() - t0:.0f} s")
    new = {key(r) for r in rows}
    return [r for r in old if key(r) not in new] + rows, len(rows)


# --------------------------------------------------------------------------- report
VALUE_KEYS = ("q", "g", "bias", "rel_bias", "bias_min")  # the table's columns, summarize_value's keys


def value_table(cross: Dict[str, Any], summary: Dict[str, Any]) -> List[str]:
    """table.md's value-bias lines from cross.json's ``value_rows``, a blank line first (none
    without rows: the table.md of a cross.json without them is unchanged): per method and side, Q,
    G, Q - G, (Q - G) / |G| and min-critic Q - G, mean +- SE over seeds; the difference of the
    relative bias (expectjax - sb3, Welch p, bootstrap CI). The per-seed values and the
    comparison go to ``summary["value_bias"]`` (removed without rows)."""
    rows = cross.get("value_rows") or []
    if not rows:
        summary.pop("value_bias", None)
        return []
    p = _peer()
    v0 = rows[0]["value_bias"]
    md = ["", f"Value-estimation bias of each final policy's own critics on MJX, along the nominal MJX episodes above "
          f"({cross['episodes']} per policy, the same initial states): Q = critic 0 at (s, mu(s)) (the critic the "
          f"actor maximises), G = the discounted return that followed (gamma {v0['gamma']}), averaged over the "
          f"visited states, less those of an episode cut by the {v0['episode_length']}-step limit within "
          f"{v0['horizon']} steps of the cut; "
          "min = the minimum over critics (one critic: Q itself). Mean +- SE over seeds:", "",
          "| method | trained by | seeds | Q | G | Q - G | (Q - G) / abs(G) | min Q - G |",
          "|---|---|---:|---:|---:|---:|---:|---:|"]

    def fmt(k, v):
        d = 3 if k == "rel_bias" else 1
        return "-" if not v else (f"{v[0]:.{d}f}" if len(v) == 1 else "%.*f +- %.*f" % (d, p.mean_se(v)[0], d, p.mean_se(v)[1]))

    out: Dict[str, Any] = {}
    for algo in sorted({r["algo"] for r in rows}):
        out[algo] = {}
        for tr in p.ENGINES:
            mine = sorted((r for r in rows if r["algo"] == algo and r["trained_on"] == tr), key=lambda r: r["seed"])
            if not mine:
                continue
            vals = {k: [r["value_bias"][k] for r in mine if r["value_bias"].get(k) is not None] for k in VALUE_KEYS}
            out[algo][tr] = {"seeds": [r["seed"] for r in mine], **vals}
            md.append(f"| {algo} | {tr} | {len(mine)} | " + " | ".join(fmt(k, vals[k]) for k in VALUE_KEYS) + " |")
    cmp = ["", "Relative bias (Q - G) / abs(G), expectjax - sb3:", "",
           "| method | expectjax - sb3 | Welch t (df) | Welch p | bootstrap 95% CI |", "|---|---:|---:|---:|---:|"]
    for algo, d in out.items():
        a, b = d.get("expectjax", {}).get("rel_bias", []), d.get("sb3", {}).get("rel_bias", [])
        if len(a) > 1 and len(b) > 1:
            w, bs = p.welch(a, b), p.bootstrap_diff(a, b)
            d["rel_bias_expectjax_minus_sb3"] = {"welch": w, "bootstrap": bs}
            cmp.append(f"| {algo} | {bs['diff']:.3f} | {w['t']:.2f} ({w['df']:.1f}) | {w['p']:.3f} | "
                       f"[{bs['lo']:.3f}, {bs['hi']:.3f}] |")
    summary["value_bias"] = out
    return md + (cmp if len(cmp) > 5 else [])
