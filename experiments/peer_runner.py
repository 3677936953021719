"""The peer comparison's runners (``experiments/peer_sb3.py``): the SB3 side's training
(:func:`train_sb3`, ``sb3``; torch and stable_baselines3 imported when called), the engine side's
(``python -m expectjax.run``, ``engine``), the readers of both sides' run folders, and the cross
step (``cross``: every final policy on C MuJoCo and on MJX)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

from experiments.peer_settings import (DEFAULT_ENV, GYM_ENV, REPO_ROOT, Args, engine_overrides, family_of, gym_id,
                                       sb3_kwargs, settings_of)
from experiments.peer_weights import engine_actors, mlp_actor_numpy, sb3_actor_weights, sb3_critic_weights

CROSS_SEED = 20_000  # the cross step's episodes: reset keys split(key(CROSS_SEED), episodes), the same for every policy


def _write_json(path: Path, obj) -> None:
    from expectjax.io import write_json_atomic

    write_json_atomic(path, obj)


# --------------------------------------------------------------------------- SB3 side
def gym_eval(policy, episodes: int, seed: int, gym_env: str = GYM_ENV) -> List[float]:
    """Returns of ``episodes`` deterministic episodes of ``policy`` (obs batch -> action batch) on
    Gymnasium ``gym_env`` (default Hopper-v4; C MuJoCo, its 1000-step time limit), resets seeded
    seed, seed+1, ..."""
    import gymnasium as gym

    env = gym.make(gym_env)
    rets = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        done, ret = False, 0.0
        while not done:
            a = policy(obs[None])[0]
            obs, r, term, trunc, _ = env.step(a)
            ret += float(r)
            done = term or trunc
        rets.append(ret)
    env.close()
    return rets


def td3_with_critic_rate(base):
    """``base`` (``stable_baselines3.TD3``) with the critics' Adam at a rate of its own.

    SB3's TD3 has one ``learning_rate``: ``TD3Policy`` builds the actor's and the critic's Adam
    at ``lr_schedule(1)``, and every ``train()`` starts with ``self._update_learning_rate([
    self.actor.optimizer, self.critic.optimizer])``, which sets every param group of both to
    ``lr_schedule(progress)``. The class returned takes ``critic_learning_rate`` (a float; None:
    SB3's behaviour) and, after SB3's own update, sets the critic optimiser's param groups to it:
    at construction (``_setup_model``, so the rate holds before the first ``train()`` too) and at
    every ``_update_learning_rate`` (logged as ``train/critic_learning_rate``). The actor keeps
    ``learning_rate`` as SB3 sets it. Built when called (SB3 is imported by the caller only), so
    this module imports without SB3; ``load`` works as SB3's (the rate is a saved attribute)."""

    class TD3CriticRate(base):
        def __init__(self, *args, critic_learning_rate: Optional[float] = None, **kwargs):
            self.critic_learning_rate = critic_learning_rate  # before SB3's __init__: its _setup_model reads it
            super().__init__(*args, **kwargs)

        def _setup_model(self) -> None:
            super()._setup_model()
            self._set_critic_rate()

        def _update_learning_rate(self, optimizers) -> None:
            super()._update_learning_rate(optimizers)
            if self._set_critic_rate():
                self.logger.record("train/critic_learning_rate", float(self.critic_learning_rate))

        def _set_critic_rate(self) -> bool:
            if self.critic_learning_rate is None:
                return False
            for group in self.critic.optimizer.param_groups:
                group["lr"] = float(self.critic_learning_rate)
            return True

    TD3CriticRate.__qualname__ = TD3CriticRate.__name__
    return TD3CriticRate


def sb3_algorithm(algo: str, kw: Dict[str, Any]):
    """The SB3 class ``algo`` trains with on the keyword arguments ``kw`` (:func:`sb3_kwargs`):
    the family's ``sb3_class``, made :func:`td3_with_critic_rate` where ``kw`` carries
    ``critic_learning_rate``."""
    import stable_baselines3

    cls = getattr(stable_baselines3, family_of(algo).sb3_class)
    return td3_with_critic_rate(cls) if "critic_learning_rate" in kw else cls


def train_sb3(algo: str, seed: int, s: Dict[str, Any], folder: Path, env_name: str = DEFAULT_ENV) -> Dict[str, Any]:
    """One SB3 TD3 or SAC run on ``env_name``'s Gymnasium env (``ENVS``): curve (deterministic C
    MuJoCo evaluations after the update phase of each eval_every-th step), wall times, and the
    final actor's weights (actor.npz)."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    torch.set_num_threads(1)
    gym_env = gym_id(env_name)
    env = gym.make(gym_env)
    act_dim = env.action_space.shape[0]
    fam = family_of(algo)
    extra = {}
    if fam.action_noise:
        extra["action_noise"] = NormalActionNoise(np.zeros(act_dim), s["expl_noise"] * np.ones(act_dim))
    kw = sb3_kwargs(algo, s)
    model = sb3_algorithm(algo, kw)("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **extra, **kw)
    evals: List[Dict[str, Any]] = []
    eval_time = [0.0]

    def evaluate(step):
        t = time.time()
        pol = lambda o: model.predict(o, deterministic=True)[0]  # noqa: E731  (actions in [-1, 1]: the env's box)
        rets = gym_eval(pol, s["eval_episodes"], seed=10_000 * (seed + 1), gym_env=gym_env)
        evals.append({"step": int(step), "mean": float(np.mean(rets)), "returns": rets})
        eval_time[0] += time.time() - t

    class EvalAtSteps(BaseCallback):
        # on_rollout_start runs after the previous update phase: the policy of step k has seen
        # the update that follows step k's collection, as the engine's eval at a chunk boundary
        def __init__(self):
            super().__init__()
            self.next = s["eval_every"]

        def _on_rollout_start(self):
            if self.num_timesteps >= self.next:
                evaluate(self.num_timesteps)
                self.next += s["eval_every"]

        def _on_step(self):
            return True

    t0 = time.time()
    model.learn(total_timesteps=s["steps"], callback=EvalAtSteps())
    if not evals or evals[-1]["step"] < model.num_timesteps:
        evaluate(model.num_timesteps)
    wall = time.time() - t0
    w = sb3_actor_weights(model)
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / f"actor_seed{seed}.npz", **w)
    if hasattr(model, "critic"):  # the critics too (ContinuousCritic), for the value-bias diagnostic
        np.savez(folder / f"critic_seed{seed}.npz", **sb3_critic_weights(model))
    rec = {"engine": "sb3", "env": gym_env, "algo": algo, "seed": seed, "steps": int(model.num_timesteps), "settings": s, "evals": evals,
           "wall_s": round(wall, 2), "eval_wall_s": round(eval_time[0], 2),
           "train_steps_per_s": round(model.num_timesteps / max(wall - eval_time[0], 1e-9), 1),
           "versions": {"stable_baselines3": __import__("stable_baselines3").__version__, "torch": torch.__version__,
                        "gymnasium": gym.__version__, "mujoco": __import__("mujoco").__version__}}
    _write_json(folder / f"seed{seed}.json", rec)
    return rec


def cmd_sb3(a: Args) -> int:
    s = settings_of(a)
    for seed in a.only_seeds or range(a.seeds):  # seed-major: every method has as many seeds at any time
        for algo in a.algos:
            folder = Path(a.root) / "sb3" / algo
            if (folder / f"seed{seed}.json").exists():
                print(f"sb3 {algo} seed {seed}: done, kept", flush=True)
                continue
            rec = train_sb3(algo, seed, s, folder, a.env)
            print(f"sb3 {algo} seed {seed}: final {rec['evals'][-1]['mean']:.1f}, wall {rec['wall_s']:.0f} s, "
                  f"{rec['train_steps_per_s']:.0f} steps/s", flush=True)
    return 0


# --------------------------------------------------------------------------- engine side
def cmd_engine(a: Args) -> int:
    s = settings_of(a)
    for algo in a.algos:
        out = Path(a.root) / "expectjax" / algo
        if (out / "summary.json").exists():
            print(f"expectjax {algo}: done, kept", flush=True)
            continue
        argv = engine_overrides(algo, a.seeds, str(out), s, a.env) + ["overwrite=true"]
        print("python -m expectjax.run " + " ".join(argv), flush=True)
        t0 = time.time()
        subprocess.run([sys.executable, "-m", "expectjax.run", *argv], check=True,
                       env={**os.environ, "PYTHONPATH": str(REPO_ROOT)})
        print(f"expectjax {algo}: {time.time() - t0:.0f} s", flush=True)
    return 0


# --------------------------------------------------------------------------- reading results
def read_sb3(root: Path, algo: str) -> List[Dict[str, Any]]:
    folder = root / "sb3" / algo
    return [json.loads(p.read_text()) for p in sorted(folder.glob("seed*.json"), key=lambda p: int(p.stem[4:]))]


def read_engine(root: Path, algo: str) -> Optional[Dict[str, Any]]:
    """The engine run folder's curves (evals.jsonl nominal returns on MJX) and summary (None
    while it runs: the curves so far, the wall time of its last chunk)."""
    folder = root / "expectjax" / algo
    if not (folder / "evals.jsonl").exists():
        return None
    rows = [json.loads(line) for line in (folder / "evals.jsonl").read_text().splitlines() if line.strip()]
    summary = json.loads((folder / "summary.json").read_text()) if (folder / "summary.json").exists() else None
    seeds = sorted({r["seed"] for r in rows})
    curves = {sd: sorted(((r["step"], r["nominal"]) for r in rows if r["seed"] == sd)) for sd in seeds}
    n = min(len(c) for c in curves.values())  # an evaluation being written: its complete steps only
    curves = {sd: c[:n] for sd, c in curves.items()}
    final_source = None
    if summary is not None and n and curves[seeds[0]][-1][0] < summary.get("steps_per_run", 0):
        # eval_every leaves out the last step: the final policy's MJX score from eval.json (eval=true),
        # else from the cross step's MJX cells (the same final parameters, the cross step's episodes)
        last = summary.get("steps_per_run", 0)
        final = {}
        if (folder / "eval.json").exists():
            final = {r["seed"]: r["nominal"]["mean"] for r in json.loads((folder / "eval.json").read_text())["runs"]}
            final_source = "eval.json"
        elif (root / "cross.json").exists():
            final = {r["seed"]: r["mean"] for r in json.loads((root / "cross.json").read_text())["rows"]
                     if r["algo"] == algo and r["trained_on"] == "expectjax" and r["scored_on"] == "mjx"}
            final_source = "cross.json (MJX cells)"
        if set(final) >= set(seeds):
            curves = {sd: c + [(last, final[sd])] for sd, c in curves.items()}
        else:
            final_source = None
    wall = summary.get("wall_s") if summary else None
    if wall is None and (folder / "metrics.jsonl").exists():
        lines = (folder / "metrics.jsonl").read_text().splitlines()
        wall = json.loads(lines[-1])["time"] if lines else None
    return {"folder": str(folder), "summary": summary, "curves": curves, "wall_s": wall, "final_source": final_source}


def curves_table(root: Path, algo: str, env: str = DEFAULT_ENV) -> Dict[str, Dict[str, Any]]:
    """{engine: {"steps": [...], "per_seed": {seed: [returns]}, "wall_s": .., "finished": ..}} as measured."""
    out: Dict[str, Dict[str, Any]] = {}
    sb = read_sb3(root, algo)
    if sb:
        steps = [e["step"] for e in sb[0]["evals"]]
        out["sb3"] = {"steps": steps, "per_seed": {r["seed"]: [e["mean"] for e in r["evals"]] for r in sb},
                      "wall_s": sum(r["wall_s"] for r in sb), "eval_wall_s": sum(r["eval_wall_s"] for r in sb),
                      "simulator": f"C MuJoCo (Gymnasium {gym_id(env)})", "finished": True}
    en = read_engine(root, algo)
    if en and en["curves"] and next(iter(en["curves"].values())):
        steps = [st for st, _ in next(iter(en["curves"].values()))]
        out["expectjax"] = {"steps": steps, "per_seed": {sd: [v for _, v in c] for sd, c in en["curves"].items()},
                            "wall_s": en["wall_s"], "finished": en["summary"] is not None,
                            "compile_s": (en["summary"] or {}).get("first_chunk_s (compile + 1 chunk)"),
                            "final_point_source": en["final_source"],
                            "simulator": "MJX (float32)"}
    return out


def cpu_seconds(log: Path) -> Dict[str, float]:
    """CPU seconds (user + system) of each side's process per method, from the sampler's log
    (lines ``unix_time pid cpu_s command``; the largest sample of each process)."""
    best: Dict[tuple, float] = {}
    if not log.exists():
        return {}
    for line in log.read_text().splitlines():
        parts = line.split(maxsplit=3)
        if len(parts) < 4:
            continue
        _, pid, cpu, cmd = parts
        if "peer_sb3.py sb3" in cmd:
            key = "sb3 " + cmd.split("algos=")[1].split()[0]
        elif "expectjax.run" in cmd and "algo=" in cmd:
            key = "expectjax " + cmd.split("algo=")[1].split()[0]
        else:
            continue
        best[(key, pid)] = max(best.get((key, pid), 0.0), float(cpu))
    out: Dict[str, float] = {}
    for (key, _), v in best.items():
        out[key] = out.get(key, 0.0) + v
    return out


# --------------------------------------------------------------------------- cross-engine step
def mjx_scores(weights: List[Dict[str, np.ndarray]], episodes: int, seed: int, env: str = DEFAULT_ENV) -> np.ndarray:
    """(P, episodes) returns of P MLP actors on MJX ``env`` (default hopper; the engine's env and defaults), all
    policies in one vmapped rollout (expectjax.evaluate's evaluator: deterministic actions,
    episodes end at termination or the 1000-step limit)."""
    import jax
    import jax.numpy as jnp

    from expectjax import config as config_lib
    from expectjax import evaluate
    from expectjax.envs.registry import make_env

    gym_id(env)
    env = make_env(config_lib.make(env=env))
    n = len([k for k in weights[0] if k.startswith("W")])

    def act(w, obs, head):
        h = obs
        for i in range(n):
            h = h @ w[f"W{i}"] + w[f"b{i}"]
            h = jnp.maximum(h, 0.0) if i < n - 1 else jnp.tanh(h)
        return h  # the control range of every env in ENVS is [-1, 1]

    ev = evaluate.make_evaluator(env, act)
    stacked = {k: jnp.stack([jnp.asarray(w[k]) for w in weights]) for k in weights[0]}
    ref = jnp.asarray(env.uset.reference, jnp.float32)[None]
    heads = jnp.zeros((len(weights),), jnp.int32)
    rets = ev.returns_runs(stacked, heads, ref, jax.random.key(seed), episodes=episodes, chunk_size=episodes)
    return np.asarray(rets)[:, 0, :]


def cmd_cross(a: Args) -> int:
    """The 2x2 table's cells: every final policy of both sides scored on C MuJoCo and on MJX.

    C MuJoCo: ``expectjax.cross_engine.mujoco_returns`` (Gymnasium's ``<Env>-v4`` started from the
    engine's reset states of ``split(key(CROSS_SEED), episodes)``). MJX: :func:`mjx_scores`, every policy in one
    vmapped rollout from those same reset states (what ``cross_engine.mjx_returns`` computes for
    one policy, without its one compile per policy). Every policy plays the same episodes."""
    from expectjax import cross_engine

    root = Path(a.root)
    policies = []  # (algo, trained_on, seed, weights)
    for algo in a.algos:
        for r in (read_sb3(root, algo) if "sb3" in a.sides else ()):
            policies.append((algo, "sb3", r["seed"], dict(np.load(root / "sb3" / algo / f"actor_seed{r['seed']}.npz"))))
        folder = root / "expectjax" / algo
        if "expectjax" in a.sides and (folder / "summary.json").exists():
            policies += [(algo, "expectjax", e["seed"], e["weights"]) for e in engine_actors(folder)]
    if not policies:
        print(f"cross: no finished runs under {root}", file=sys.stderr)
        return 2
    path = root / "cross.json"
    old = json.loads(path.read_text()) if path.exists() else {"rows": []}
    if old.get("episodes", a.episodes) != a.episodes:
        print(f"cross: {path} has {old['episodes']} episodes per cell, not {a.episodes}: remove it or match it",
              file=sys.stderr)
        return 2
    cell = lambda r: (r["algo"], r["trained_on"], r["seed"], r["scored_on"])  # noqa: E731
    have = set() if a.rescore else {cell(r) for r in old["rows"]}
    todo = {sim: [p for p in policies if (p[0], p[1], p[2], sim) not in have] for sim in a.sims}
    rows = []
    t0 = time.time()
    scorer = {"mujoco": "expectjax.cross_engine.mujoco_returns",
              "mjx": "peer_sb3.mjx_scores (expectjax.evaluate.make_evaluator)"}  # cross.json's record, as committed
    if "mujoco" in a.sims:
        for algo, tr, seed, w in todo["mujoco"]:
            # the engine's initial states written into C MuJoCo: the MJX episodes' starts
            rets = np.asarray(cross_engine.mujoco_returns(mlp_actor_numpy(w), a.env, a.episodes, CROSS_SEED),
                              np.float64).tolist()
            rows.append({"algo": algo, "trained_on": tr, "seed": seed, "scored_on": "mujoco", "scorer": scorer["mujoco"],
                         "mean": float(np.mean(rets)), "returns": rets})
    if "mjx" in a.sims and todo["mjx"]:  # all policies in one program (cross_engine.mjx_returns compiles one per policy)
        for (algo, tr, seed, w), m in zip(todo["mjx"], mjx_scores([p[3] for p in todo["mjx"]], a.episodes, CROSS_SEED, a.env)):
            rows.append({"algo": algo, "trained_on": tr, "seed": seed, "scored_on": "mjx", "scorer": scorer["mjx"],
                         "mean": float(m.mean()), "returns": m.tolist()})
    value_rows, n_value = old.get("value_rows", []), 0
    if a.value and "mjx" in a.sims:  # each policy's own critics along the same MJX episodes
        from experiments import peer_value

        value_rows, n_value = peer_value.cross_value_rows(root, policies, a.episodes, a.env, settings_of(a)["gamma"],
                                                          value_rows, a.rescore)
    # merged into cross.json: a cell scored again replaces its old row
    new = {cell(r) for r in rows}
    rows = [r for r in old["rows"] if cell(r) not in new] + rows
    _write_json(path, {"episodes": a.episodes, "seed": CROSS_SEED, "rows": rows,
                       **({"value_rows": value_rows} if value_rows else {}),
                       "wall_s": round(old.get("wall_s", 0.0) + time.time() - t0, 1)})
    print(f"wrote {path} ({len(new)} cells scored, {len(rows)} in all; {n_value} value rows scored, "
          f"{len(value_rows)} in all; {time.time() - t0:.0f} s)")
    return 0
