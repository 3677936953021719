"""Execute notebooks/quickstart, robustness and autoexpectrl.ipynb top to bottom with nbclient.

Each notebook's PARAMETERS cell (tagged "parameters") is replaced by a tiny budget on the toy
env ``pointmass`` writing into a tmp folder; any cell error fails the test, and the files the
notebook promises (metrics, params, eval.json, PNGs) are checked. The heatmap branch of the
robustness notebook (2-D sets; a real hopper2 run takes minutes to compile on a CPU) is
executed on a synthetic 2-D eval.json. Also: the committed notebooks are exactly what
notebooks/_make_notebooks.py writes, with outputs cleared.
"""

from __future__ import annotations

import ast
import importlib.util
import json
import pathlib

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[1] / "notebooks"
CELL_TIMEOUT = 600

TINY = dict(  # shared by the three notebooks: compiles and trains in seconds on a CPU
    env="pointmass", seeds=2, steps=2000, num_envs=4, learning_starts=500, chunk_steps=500, hidden=[16, 16],
    buffer_size=5000, batch_size=32, extra=["gradient_steps=50", "policy_delay=2"], progress=False,
)
PARAMS = {
    "quickstart": dict(TINY, alphas=[0.3, 0.5], tensorboard=False),
    "robustness": dict(TINY, algo="expectrl", alpha=0.3, dr=False, seeds=1, reuse=None, grid=5, episodes=2,
                       episode_length=None),
    "autoexpectrl": dict(TINY, arms=[0.2, 0.3, 0.4, 0.5], eta=0.2, steps=3000, nominal_episodes=2),
}


def _load_generator():
    spec = importlib.util.spec_from_file_location("_make_notebooks", NOTEBOOKS / "_make_notebooks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _read(name):
    return nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)


def _params_cell(nb):
    cells = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(cells) == 1, "exactly one cell tagged 'parameters'"
    return cells[0]


def _assigned(src: str) -> set[str]:
    return {t.id for node in ast.parse(src).body if isinstance(node, ast.Assign) for t in node.targets}


def _execute(nb, timeout=CELL_TIMEOUT):
    client = NotebookClient(nb, kernel_name="python3", timeout=timeout,
                            resources={"metadata": {"path": str(NOTEBOOKS)}})
    client.execute()  # raises CellExecutionError on any cell error
    return nb


def _text(nb) -> str:
    return "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))


def _run(name, out: pathlib.Path, **kw):
    nb = _read(name)
    cell = _params_cell(nb)
    params = dict(PARAMS[name], out=str(out), **kw)
    missing = _assigned(cell.source) - set(params)
    assert not missing, f"the test's parameters lack {sorted(missing)} of {name}'s parameters cell"
    cell.source = "\n".join(f"{k} = {v!r}" for k, v in params.items())
    return _execute(nb)


def test_notebooks_are_generated_and_cleared():
    gen = _load_generator()
    for name, built in gen.build().items():
        nb = _read(name)
        assert all(not c.get("outputs") and c.get("execution_count") is None for c in nb.cells
                   if c.cell_type == "code"), f"commit {name}.ipynb with outputs cleared"
        assert [(c.cell_type, c.source, c.metadata.get("tags", [])) for c in nb.cells] == \
               [(c.cell_type, c.source, c.metadata.get("tags", [])) for c in built.cells], \
            f"{name}.ipynb differs from notebooks/_make_notebooks.py: rerun it"
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert 'if "google.colab" in sys.modules:' in code[0].source and "%pip install" in code[0].source
        assert "parameters" in code[1].metadata.get("tags", [])


def test_quickstart(tmp_path):
    out = tmp_path / "quickstart"
    out.mkdir()  # a previous run of the notebook: replaced, not appended to (overwrite=true appends)
    (out / "config.json").write_text("{}")
    (out / "metrics.jsonl").write_text('{"step": 0, "run": 0, "alpha": 0.1}\n')
    nb = _run("quickstart", out)
    for f in ("config.json", "runs.json", "metrics.jsonl", "summary.json", "learning_curves.png", "q_curves.png"):
        assert (out / f).is_file(), f
    assert len(list((out / "params").glob("run*.msgpack"))) == 4  # 2 alphas x 2 seeds, one program
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 4 * 4 and {r["alpha"] for r in rows} == {0.3, 0.5}  # 4 chunks x 4 runs, no rerun rows
    text = _text(nb)
    assert "alpha=0.3: final training return" in text and "metrics.jsonl" in text and "notebook ran in" in text


def test_robustness(tmp_path):
    out = tmp_path / "robustness"
    nb = _run("robustness", out)
    ev = json.loads((out / "eval.json").read_text())
    assert ev["eval"]["points"] == 5 and len(ev["runs"]) == 1 and ev["runs"][0]["worst"] is not None
    assert (out / "eval.csv").is_file() and (out / "return_vs_mass.png").is_file()
    assert not (out / "heatmap.png").exists()
    text = _text(nb)
    assert "worst    over 1 run(s)" in text and "average  over 1 run(s)" in text and "1-D set: no heatmap" in text


def _synthetic_eval(folder: pathlib.Path):
    """An eval.json of hopper2's schema (2-D set) on a 4 x 3 grid, two runs."""
    import numpy as np

    x0, x1 = np.linspace(0.1, 3.0, 4), np.linspace(0.1, 3.0, 3)
    pts = np.array([[a, b] for a in x0 for b in x1])
    runs = []
    for i in range(2):
        mean = 1000 - 200 * (pts[:, 0] - 1.0) ** 2 - 50 * (pts[:, 1] - 3.53) ** 2 + 10 * i
        k = int(np.argmin(mean))
        runs.append({"index": i, "seed": i, "alpha": 0.3, "name": f"seed{i}_alpha0.3", "head": 0,
                     "nominal": {"mean": 990.0, "std": 5.0, "episodes": 3},
                     "worst": float(mean.min()), "average": float(mean.mean()), "worst_point": pts[k].tolist(),
                     "per_point_mean": mean.tolist(), "per_point_std": [5.0] * len(pts)})
    folder.mkdir(parents=True)
    (folder / "eval.json").write_text(json.dumps({
        "run_folder": str(folder), "env": "hopper2", "algo": "expectrl", "dr": False, "nominal_only": False,
        "set": {"name": "hopper2", "names": ["world_friction", "torso_mass"], "low": [0.1, 0.1], "high": [3.0, 3.0],
                "reference": [1.0, 3.53]},
        "eval": {"grid": 4, "episodes": 3, "points": len(pts)}, "points": pts.tolist(), "runs": runs}))


def test_robustness_heatmap_branch(tmp_path):
    """The notebook's install, setup and report cells on a synthetic 2-D eval.json."""
    out = tmp_path / "hopper2"
    _synthetic_eval(out)
    nb = _read("robustness")
    code = [c for c in nb.cells if c.cell_type == "code"]
    keep = [code[0], code[2]] + [c for c in code if "report" in c.metadata.get("tags", [])]
    assert len(keep) == 5
    setup = nbformat.v4.new_code_cell(f"from pathlib import Path\nout_dir = Path({str(out)!r})")
    nb.cells = [keep[0], keep[1], setup] + keep[2:]
    text = _text(_execute(nb, timeout=120))
    for f in ("heatmap.png", "return_vs_world_friction.png", "return_vs_torso_mass.png"):
        assert (out / f).is_file(), f
    assert "set hopper2: world_friction [0.1, 3] x torso_mass [0.1, 3]" in text and "K = 12 points" in text


def test_autoexpectrl(tmp_path):
    out = tmp_path / "auto"
    nb = _run("autoexpectrl", out)
    for f in ("metrics.jsonl", "arm_probs.png", "learning_curves.png", "eval.json"):
        assert (out / f).is_file(), f
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert all(len(r["arm_probs"]) == 4 for r in rows)
    text = _text(nb)
    assert text.count("-> best arm alpha=") == 2 and "nominal return" in text


@pytest.mark.parametrize("name", list(PARAMS))
def test_parameters_cover_the_notebook(name):
    """The test budgets name every parameter of the notebooks (none silently left at GPU size)."""
    assert _assigned(_params_cell(_read(name)).source) == set(PARAMS[name]) | {"out"}
