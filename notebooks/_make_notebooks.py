"""Writes notebooks/quickstart.ipynb, robustness.ipynb and autoexpectrl.ipynb (outputs cleared).

The notebooks are generated so that a review reads plain Python and Markdown, not JSON:

    python notebooks/_make_notebooks.py          # rewrite the three notebooks
    python notebooks/_make_notebooks.py --check  # exit 1 if a committed notebook differs

Every notebook runs top to bottom, in Colab or in a checkout: the first code cell installs the
package in Colab only, the second is the PARAMETERS cell (tagged ``parameters``, papermill
style) holding the budget, the third imports. ``tests/test_notebooks.py`` executes each
notebook with the parameters cell replaced by a tiny budget on the toy env ``pointmass``.
Paper sections are those of "Bootstrapping Expectiles in RL" as compiled: 3 Background,
4 ExpectRL (4.1 expectile Bellman operator, 4.2 the loss, 4.3 with DR, 4.4 AutoExpectRL),
5 MuJoCo results (Table 1), 6 robust benchmark (Tables 2 and 3).
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

INSTALL = '''\
# Colab only: install expectjax and its dependencies (JAX, Brax, MuJoCo MJX, Flax, Optax, ...).
# In a checkout (`make install`, or the repository's .venv) this cell does nothing.
# NOTE: expectjax has no public URL yet; the URL below is a placeholder - replace it with the
# repository's address once it is published. On a GPU runtime (Runtime > Change runtime type),
# Colab's preinstalled CUDA build of jax is kept if it satisfies expectjax's version pin.
import sys
if "google.colab" in sys.modules:
    %pip install -q "expectjax @ git+https://github.com/expectjax/expectjax"'''

SETUP = '''\
import json
import shutil
import sys
import time
import warnings
from pathlib import Path

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm without ipywidgets: text bars
try:
    import expectjax
except ImportError:  # a checkout without `pip install -e .`: import from the repository root
    for d in [Path.cwd(), *Path.cwd().parents]:
        if (d / "expectjax" / "run.py").is_file():
            sys.path.insert(0, str(d))
            break
    import expectjax

import jax
import numpy as np
from IPython.display import Image, display

from expectjax import config as config_lib
from expectjax import plots, run
from expectjax.layout import RunFolder  # the run folder's file names

print("expectjax from", Path(expectjax.__file__).parent, "| jax", jax.__version__, "| devices:", jax.devices())


def overrides(**kw):
    """``key=value`` strings of expectjax.config.Config, as the CLI takes them (lists as a,b,c)."""
    args = []
    for k, v in kw.items():
        if isinstance(v, (list, tuple)):
            v = ",".join(str(x) for x in v)
        elif isinstance(v, bool):
            v = str(v).lower()
        elif v is None:
            v = "null"
        args.append(f"{k}={v}")
    return args


def clear_run_folder(path):
    """overwrite=true lets expectjax write into an existing folder, but metrics.jsonl is appended
    to; a rerun of this notebook starts clean instead: a previous *run folder* (one holding a
    config.json) at ``path`` is removed. Any other non-empty folder is left alone."""
    p = Path(path)
    if RunFolder(p).is_run_folder():
        print(f"removing the previous run folder {p}")
        shutil.rmtree(p)


def read_jsonl(path):
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def show(fig, path):
    """Saves a matplotlib Figure as PNG and displays the PNG (works without pyplot)."""
    plots.save(fig, path)
    display(Image(filename=str(path)))


t_notebook = time.time()'''


def _cells(spec, name):
    """``spec``: a list of ("md" | "code", source[, tags]); deterministic cell ids."""
    cells = []
    for i, item in enumerate(spec):
        kind, src = item[0], item[1]
        tags = list(item[2]) if len(item) > 2 else []
        cell = new_markdown_cell(src) if kind == "md" else new_code_cell(src)
        cell["id"] = f"{name}-{i:02d}"
        if tags:
            cell.metadata["tags"] = tags
        cells.append(cell)
    return cells


def _notebook(spec, name):
    nb = new_notebook(cells=_cells(spec, name))
    nb.metadata = {
        "kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
        "language_info": {"name": "python"},
        "accelerator": "GPU",  # Colab: open with a GPU runtime
        "colab": {"provenance": []},
    }
    nbformat.validate(nb)
    return nb


# ----------------------------------------------------------------------------------------- quickstart
def quickstart():
    return _notebook([
        ("md", """\
# ExpectRL quickstart: an expectile sweep in one compiled program

*Bootstrapping Expectiles in RL*, Section 4: **ExpectRL** is TD3 with a single critic whose $L_2$
loss is replaced by the expectile loss $L_2^\\alpha(u) = |\\alpha - \\mathbb 1_{u<0}|\\,u^2$
(Section 4.2; expectiles are defined in Section 3.3). Bootstrapping an $\\alpha$-expectile of the
next-state value instead of its mean is the expectile Bellman operator of Section 4.1: for
$\\alpha < 1/2$ its fixed point equals a robust value over an uncertainty set $\\mathcal E$ of
transition kernels (the section's second theorem), a pessimism that replaces TD3's twin-critic
trick. $\\alpha = 1/2$ is plain TD3 with one critic.

This notebook trains ExpectRL for $\\alpha \\in \\{0.3, 0.5\\}$ and two seeds, **all four runs in one
jitted, vmapped program** (`python -m expectjax.run` under the hood), plots the learning curves
from `metrics.jsonl` and shows the output folder.

The defaults below are a small budget for a GPU runtime (Hopper, 300k steps per run; the paper
trains 3M, Section 5). On a CPU, use `env = "pointmass"` (a seconds-to-compile toy of this
project) with a few thousand steps."""),
        ("code", INSTALL),
        ("code", '''\
# PARAMETERS (papermill-style: this cell is tagged "parameters"; the tests replace it)
env = "hopper"              # a base env (hopper, walker2d, ant, ...) or "pointmass" (toy, CPU)
alphas = [0.3, 0.5]         # expectile levels, swept in ONE compiled program (paper: 0.2 .. 0.5)
seeds = 2                   # runs per alpha
steps = 300_000             # env steps per run (paper, Section 5: 3M)
num_envs = 100              # env slots per run stepping in one batched physics call
learning_starts = 70_000    # random actions, no updates, before this many steps (paper: 7e4)
chunk_steps = 10_000        # env steps between host syncs (one metrics row per run per chunk)
hidden = [400, 300]         # actor and critic hidden layers (paper: [400, 300])
buffer_size = 300_000       # replay buffer per run (paper: 3e5)
batch_size = 100            # paper: 100
tensorboard = True          # also write TensorBoard event files (out/tb)
progress = True             # progress bar
extra = []                  # any other key=value overrides, e.g. ["gamma=0.98"]
out = "runs/notebook-quickstart"  # output folder (a previous run folder there is replaced)''',
         ["parameters"]),
        ("code", SETUP),
        ("md", """\
## Train

`run.main(argv)` is the CLI in-process: it parses the `key=value` overrides against
`expectjax.config.Config` (paper hyperparameters by default: Appendix *Hyperparameters*), builds
the env and the pure trainer, compiles **one** program for all `len(alphas) x seeds` runs and
trains them chunk by chunk. The first chunk includes the compilation."""),
        ("code", '''\
argv = overrides(env=env, algo="expectrl", alpha=alphas, seeds=seeds, steps=steps, num_envs=num_envs,
                 learning_starts=learning_starts, chunk_steps=chunk_steps, hidden=hidden,
                 buffer_size=buffer_size, batch_size=batch_size, ckpt_every=0, tensorboard=tensorboard,
                 progress=progress, out=out, overwrite=True) + list(extra)
c = config_lib.parse(argv)  # validates: a bad key or value raises ConfigError naming it
print("equivalent command:\\n  python -m expectjax.run " + " ".join(argv))
print(f"{len(run.run_specs(c))} runs x {c.steps:,} steps, UTD {c.gradient_steps / c.train_freq:g}, "
      f"hidden {c.hidden}")
clear_run_folder(out)
t0 = time.time()
rc = run.main(argv)
assert rc == 0, f"training failed with exit code {rc}: see the message above"
out_dir = Path(out)
folder = RunFolder(out_dir)
print(f"trained in {time.time() - t0:.1f} s -> {out_dir.resolve()}")'''),
        ("md", """\
## Learning curves

`metrics.jsonl` holds one row per chunk and run: `step`, `run`, `seed`, `alpha`, `return` (mean
return of the training episodes that ended in the chunk, with exploration noise), `critic_loss`,
`actor_loss`, `q` (mean $Q(s,a)$ on the sampled batches) and `arm_probs`. Below: mean and
standard error over seeds per $\\alpha$. The $Q$ estimates show the pessimism directly: a lower
$\\alpha$ bootstraps a lower expectile of the next-state value, hence a smaller $Q$."""),
        ("code", '''\
rows = read_jsonl(folder.metrics)
show(plots.learning_curves(plots.curves_from_metrics(rows, key="return"),
                           title=f"ExpectRL on {env}: training return"),
     out_dir / "learning_curves.png")
show(plots.learning_curves(plots.curves_from_metrics(rows, key="q"), ylabel="mean Q(s, a) on batches",
                           title=f"ExpectRL on {env}: critic estimate (lower alpha, more pessimism)"),
     out_dir / "q_curves.png")'''),
        ("md", """\
## Final returns

`summary.json` holds wall time, throughput and, per run, the return of the last chunk that
finished an episode. For the protocol's score (30 deterministic episodes at the nominal
physics, Table 1) run `python -m expectjax.evaluate run=<out> nominal_only=true` or see the
robustness notebook."""),
        ("code", '''\
summary = json.loads(folder.summary.read_text())
runs = json.loads(folder.runs.read_text())
print(f"wall {summary['wall_s']} s, {summary['env_steps_per_s_total']:,.0f} env steps/s over all runs")
for a in alphas:
    finals = [summary["final_return"][r["name"]] for r in runs if r["alpha"] == a]
    finals = [x for x in finals if x is not None]
    m, se = plots.mean_se(finals) if finals else (float("nan"), float("nan"))
    print(f"alpha={a:g}: final training return {float(m):9.2f} +- {float(se):.2f} (se over {len(finals)} seeds)")'''),
        ("md", """\
## Where the files are

One folder per invocation (`out=`): `config.json` (the resolved config: rerun it with
`python -m expectjax.run` and the same keys), `runs.json` (run index, seed, alpha in program
order), `metrics.jsonl`, `params/run*.msgpack` (final actor and critic per run, flax msgpack),
`checkpoints/` (orbax; `resume=<out>` continues a killed run), `tb/` (TensorBoard:
`%load_ext tensorboard` then `%tensorboard --logdir <out>/tb`), `summary.json`, and the PNGs
written above."""),
        ("code", '''\
for p in sorted(out_dir.rglob("*")):
    rel = p.relative_to(out_dir)
    if p.is_file() and len(rel.parts) <= 2:
        print(f"{str(rel):45s} {p.stat().st_size:>10,d} bytes")
print("\\nruns.json:", json.dumps(runs))
print(f"notebook ran in {time.time() - t_notebook:.1f} s")'''),
    ], "quickstart")


# ---------------------------------------------------------------------------------------- robustness
def robustness():
    return _notebook([
        ("md", """\
# Robustness: returns over an uncertainty set of physics parameters

The robust benchmark of Section 6 (M2TD3's protocol): a policy trained on the nominal physics
(or with domain randomisation, Section 4.3, `dr=True`) is evaluated on a grid of the set's
parameters $\\omega_1, \\dots, \\omega_K$: 10 points per dimension ($K$ = 10, 100, 1000 for 1-D,
2-D, 3-D sets), 30 episodes each. $R_k$ is the mean return at $\\omega_k$; the scores are the
**worst case** $\\min_k R_k$ and the **average** $\\frac1K \\sum_k R_k$ (Tables 2 and 3). The sets are
listed in the paper's appendix *Uncertainty sets used for Robust benchmark*.

Defaults: ExpectRL ($\\alpha = 0.3$) on **hopper2**, world friction $[0.1, 3] \\times$ torso mass
$[0.1, 3]$ (reference $(1.0, 3.53)$), a 2-D set drawn as a heatmap; on a 1-D set (e.g. `hopper1`,
or the toy `pointmass`, whose set is its mass in $[0.5, 3]$) the notebook draws return against
the parameter. The paper trains 4M steps for 2-D sets and 10 seeds; 300k steps here is a small
GPU budget. Set `reuse` to evaluate a finished run folder instead of training."""),
        ("code", INSTALL),
        ("code", '''\
# PARAMETERS (papermill-style: this cell is tagged "parameters"; the tests replace it)
env = "hopper2"             # a robust set: hopper1..3, walker1..3, ant1..3, ... or "pointmass" (toy, CPU)
algo = "expectrl"           # expectrl | td3 | td3_single | auto
alpha = 0.3                 # expectile level (expectrl only)
dr = False                  # domain randomisation: omega ~ U(set) at every episode reset (Section 4.3)
seeds = 1
steps = 300_000             # env steps per run (paper, Section 6: 2M / 4M / 5M for 1-D / 2-D / 3-D sets)
num_envs = 100
learning_starts = 70_000
chunk_steps = 10_000
hidden = [400, 300]
buffer_size = 300_000
batch_size = 100
extra = []                  # any other key=value overrides of expectjax.config.Config
reuse = None                # a finished run folder to evaluate instead of training (e.g. "runs/...")
grid = 10                   # grid points per dimension (protocol: 10)
episodes = 30               # episodes per grid point (protocol: 30)
episode_length = None       # cap on steps per evaluation episode (None: the env's 1000; protocol)
progress = True
out = "runs/notebook-robustness"  # output folder when training (a previous run folder there is replaced)''',
         ["parameters"]),
        ("code", SETUP),
        ("md", """\
## Train (or reuse a finished run)

Nominal training: every episode uses the set's reference $\\omega$ unless `dr=True`."""),
        ("code", '''\
if reuse:
    out_dir = Path(reuse)
    assert RunFolder(out_dir).is_run_folder(), f"reuse={reuse!r} is not a run folder (no config.json)"
    print(f"reusing {out_dir}: {json.loads(RunFolder(out_dir).config.read_text())['env']}")
else:
    argv = overrides(env=env, algo=algo, alpha=alpha if algo == "expectrl" else None, dr=dr, seeds=seeds,
                     steps=steps, num_envs=num_envs, learning_starts=learning_starts, chunk_steps=chunk_steps,
                     hidden=hidden, buffer_size=buffer_size, batch_size=batch_size, ckpt_every=0,
                     tensorboard=False, progress=progress, out=out, overwrite=True) + list(extra)
    config_lib.parse(argv)  # validates: a bad key or value raises ConfigError naming it
    print("equivalent command:\\n  python -m expectjax.run " + " ".join(argv))
    clear_run_folder(out)
    t0 = time.time()
    rc = run.main(argv)
    assert rc == 0, f"training failed with exit code {rc}: see the message above"
    out_dir = Path(out)
    print(f"trained in {time.time() - t0:.1f} s -> {out_dir.resolve()}")'''),
        ("md", """\
## Evaluate on the set's grid

`evaluate_run_folder` loads every run's final actor, builds the grid `linspace(low, high, grid)`
per dimension and plays `episodes` deterministic episodes at every point and at the reference
$\\omega$, all runs vmapped in one compiled program (episode $e$ starts from the same reset key at
every point: the points differ in physics only). It writes `eval.json` and `eval.csv` into the
run folder. The equivalent command is
`python -m expectjax.evaluate run=<folder> grid=10 episodes=30`."""),
        ("code", '''\
from expectjax.evaluate import evaluate_run_folder

t0 = time.time()
result = evaluate_run_folder(out_dir, grid=grid, episodes=episodes,
                             episode_length=episode_length, progress=progress)
print(f"{result['eval']['points']} grid points x {episodes} episodes x {len(result['runs'])} run(s) "
      f"in {time.time() - t0:.1f} s -> {RunFolder(out_dir).eval_json}")''', ["evaluate"]),
        ("md", """\
## Worst case and average

Per run: the nominal score (mean over episodes at the reference $\\omega$, Table 1's protocol),
the worst case $\\min_k R_k$ with its $\\omega$, and the average $\\frac1K\\sum_k R_k$; then mean and
standard error over runs. For reference, the paper's Table 2 reports for ExpectRL on Hopper 2
(nominal training, 4M steps, 10 seeds) an average of $2.06 \\times 10^3$ and a worst case of
$0.32 \\times 10^3$; a 300k-step run is far from that."""),
        ("code", '''\
result = json.loads(RunFolder(out_dir).eval_json.read_text())  # what evaluate_run_folder wrote
uset = result["set"]
names, D = uset["names"], len(uset["names"])
points = np.asarray(result["points"], float).reshape(-1, D)
print(f"set {uset['name']}: " + " x ".join(f"{n} [{lo:g}, {hi:g}]" for n, lo, hi in
                                          zip(names, uset["low"], uset["high"]))
      + f", reference ({', '.join(f'{x:g}' for x in uset['reference'])}), K = {len(points)} points")
num = lambda x: f"{x:10.2f}" if x is not None else f"{'non-finite':>10s}"  # noqa: E731
print(f"{'run':24s} {'nominal':>10s} {'worst':>10s} {'average':>10s}  worst point")
for r in result["runs"]:
    wp = ", ".join(f"{n}={x:.3g}" for n, x in zip(names, r["worst_point"]))
    print(f"{r['name']:24s} {num(r['nominal']['mean'])} {num(r['worst'])} {num(r['average'])}  {wp}")
for key in ("worst", "average"):
    m, se = plots.mean_se([np.nan if r[key] is None else r[key] for r in result["runs"]])
    print(f"{key:8s} over {len(result['runs'])} run(s): {float(m):.2f} +- {float(se):.2f} (se)")''',
         ["report"]),
        ("md", """\
## Return against each parameter

$R_k$ against each parameter of the set (for a set of several dimensions, averaged over the
others); the dotted line is the reference value the policy was trained at (unless `dr=True`).
On a 1-D set the band is the standard error over episodes."""),
        ("code", '''\
episodes_done = result["eval"]["episodes"]
for d, pname in enumerate(names):
    curves = {}
    for r in result["runs"]:
        mean = np.asarray(r["per_point_mean"], float)
        if D == 1:
            se = np.asarray(r["per_point_std"], float) / np.sqrt(episodes_done)
            curves[r["name"]] = (points[:, 0], mean, se)
        else:
            x, inv = np.unique(points[:, d], return_inverse=True)
            curves[r["name"]] = (x, np.bincount(inv, mean) / np.bincount(inv), None)
    extra_dims = "" if D == 1 else f" (mean over {', '.join(n for n in names if n != pname)})"
    show(plots.return_vs_param(curves, pname, reference=uset["reference"][d],
                               title=f"{result['algo']} on {uset['name']}{extra_dims}"),
         out_dir / f"return_vs_{pname}.png")''', ["report"]),
        ("md", """\
## Heatmap (sets of 2 or more dimensions)

$R_k$ over the first two parameters, one panel per run, a shared colour scale; the red cross
marks the worst cell. A 3-D set is averaged over its third parameter."""),
        ("code", '''\
if D >= 2:
    show(plots.heatmaps(points, {r["name"]: np.asarray(r["per_point_mean"], float) for r in result["runs"]},
                        names, title=f"{result['algo']} on {uset['name']}: mean return R_k"),
         out_dir / "heatmap.png")
else:
    print(f"{uset['name']} is a 1-D set: no heatmap (use env=hopper2, walker2, ... for one)")
print(f"notebook ran in {time.time() - t_notebook:.1f} s")''', ["report"]),
    ], "robustness")


# -------------------------------------------------------------------------------------- autoexpectrl
def autoexpectrl():
    return _notebook([
        ("md", """\
# AutoExpectRL: a bandit picks the expectile

Section 4.4: instead of tuning $\\alpha$, **AutoExpectRL** trains one actor and one critic with a
shared body and one head per arm $\\alpha_d \\in \\{0.2, 0.3, 0.4, 0.5\\}$ (critic head $d$ with the
$\\alpha_d$-expectile loss, the heads' losses summed; appendix *AutoExpectRL algorithm
description*). At every episode start an arm is drawn from $p_m(d) \\propto \\exp w_m(d)$ and that
actor head acts for the episode; at its end the played arm's weight moves by the return
improvement, $w_{m+1}(d_m) = w_m(d_m) + \\eta\\,(R_m - R_{m-1}) / p_m(d_m)$ (exponentially weighted
average forecasting). At test time the policy is the head of the most probable arm. Table 1
(Section 5) finds it close to the best tuned $\\alpha$.

This notebook trains `algo=auto`, plots the arm probabilities over training (the `arm_probs`
column of `metrics.jsonl`), and shows the best arm. Episodes of the random warm-up
(`learning_starts`) do not update the bandit, so the probabilities stay uniform until then.
(AutoExpectRL with domain randomisation is refused: end of Section 4.4.)"""),
        ("code", INSTALL),
        ("code", '''\
# PARAMETERS (papermill-style: this cell is tagged "parameters"; the tests replace it)
env = "hopper"              # a base env or "pointmass" (toy, CPU)
arms = [0.2, 0.3, 0.4, 0.5] # the expectile of each head (paper: 0.2, 0.3, 0.4, 0.5)
eta = 0.2                   # bandit step size
seeds = 2
steps = 300_000             # env steps per run (paper, Section 5: 3M)
num_envs = 100
learning_starts = 70_000
chunk_steps = 10_000
hidden = [400, 300]         # shared body; one output head per arm on top
buffer_size = 300_000
batch_size = 100
extra = []                  # any other key=value overrides of expectjax.config.Config
nominal_episodes = 30       # deterministic episodes of the best head at the end (0: skip)
progress = True
out = "runs/notebook-autoexpectrl"  # output folder (a previous run folder there is replaced)''',
         ["parameters"]),
        ("code", SETUP),
        ("md", "## Train"),
        ("code", '''\
argv = overrides(env=env, algo="auto", arms=arms, eta=eta, seeds=seeds, steps=steps, num_envs=num_envs,
                 learning_starts=learning_starts, chunk_steps=chunk_steps, hidden=hidden,
                 buffer_size=buffer_size, batch_size=batch_size, ckpt_every=0, tensorboard=False,
                 progress=progress, out=out, overwrite=True) + list(extra)
c = config_lib.parse(argv)  # validates: a bad key or value raises ConfigError naming it
print("equivalent command:\\n  python -m expectjax.run " + " ".join(argv))
clear_run_folder(out)
t0 = time.time()
rc = run.main(argv)
assert rc == 0, f"training failed with exit code {rc}: see the message above"
out_dir = Path(out)
print(f"trained in {time.time() - t0:.1f} s -> {out_dir.resolve()}")'''),
        ("md", """\
## Arm probabilities over training

One panel per run: $p(d)$ of every arm at the end of each chunk; the dotted line is
`learning_starts`. With raw returns in the hundreds or thousands, $\\eta f / p$ is large and the
distribution can concentrate within a few episodes: this is the rule as the paper states it."""),
        ("code", '''\
folder = RunFolder(out_dir)
rows = read_jsonl(folder.metrics)
runs = json.loads(folder.runs.read_text())
show(plots.arm_probabilities(rows, runs, arms, learning_starts=learning_starts,
                             title=f"AutoExpectRL on {env}: bandit over expectiles (eta={eta:g})"),
     out_dir / "arm_probs.png")
show(plots.learning_curves(plots.curves_from_metrics(rows, key="return", group=lambda row: "AutoExpectRL"),
                           title=f"AutoExpectRL on {env}: training return (mean over seeds)"),
     out_dir / "learning_curves.png")'''),
        ("md", """\
## The best arm

The final arm probabilities per run, and the head saved with the parameters
(`params/run*.msgpack`, key `head`): the most probable arm, which `python -m expectjax.evaluate`
and the robust grid use as the policy."""),
        ("code", '''\
from flax import serialization

final = {r["index"]: max((row for row in rows if row["run"] == r["index"]), key=lambda row: row["step"])
         for r in runs}
best = []
for r in runs:
    p = np.asarray(final[r["index"]]["arm_probs"])
    blob = folder.params(r["index"], r["name"]).read_bytes()
    head = int(np.asarray(serialization.msgpack_restore(blob)["head"]))
    best.append(arms[head])
    print(f"{r['name']:8s} final p = [{', '.join(f'{x:.3f}' for x in p)}]  -> best arm alpha={arms[head]:g} "
          f"(head {head}, p={p[head]:.3f})")
    assert head == int(np.argmax(p)), "the saved head is the most probable arm"
mean_p = np.mean([final[r["index"]]["arm_probs"] for r in runs], axis=0)
print("mean final p over runs:", {f"{a:g}": round(float(x), 3) for a, x in zip(arms, mean_p)})
print("best arm per run:", best)'''),
        ("md", """\
## Nominal score of the best head

`nominal_episodes` deterministic episodes at the nominal physics with each run's best head
(Table 1's protocol uses 30), written to `eval.json` in the run folder."""),
        ("code", '''\
if nominal_episodes:
    from expectjax.evaluate import evaluate_run_folder

    res = evaluate_run_folder(out_dir, episodes=nominal_episodes, nominal_only=True, progress=progress)
    for r in res["runs"]:
        print(f"{r['name']:8s} head {r['head']} (alpha={arms[r['head']]:g}): nominal return "
              f"{r['nominal']['mean']:.2f} +- {r['nominal']['std']:.2f} (std over {nominal_episodes} episodes)")
print(f"notebook ran in {time.time() - t_notebook:.1f} s")'''),
    ], "autoexpectrl")


NOTEBOOKS = {"quickstart": quickstart, "robustness": robustness, "autoexpectrl": autoexpectrl}


def build() -> dict:
    return {name: make() for name, make in NOTEBOOKS.items()}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    check = "--check" in argv
    stale = []
    for name, nb in build().items():
        path = HERE / f"{name}.ipynb"
        text = nbformat.writes(nb) + "\n"
        if check:
            if not path.is_file() or path.read_text() != text:
                stale.append(path.name)
        else:
            path.write_text(text)
            print(f"wrote {path}")
    if stale:
        print(f"out of date (run python notebooks/_make_notebooks.py): {', '.join(stale)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
