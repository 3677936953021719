"""The package's import graph has no cycle, lazy imports (inside functions) included.

Every ``import`` / ``from ... import`` statement of every module under expectjax/ is read with
the ``ast`` module (wherever it sits: module level, functions, ``if TYPE_CHECKING`` blocks),
relative imports resolved, and ``from PKG import NAME`` counted as an import of the submodule
``PKG.NAME`` when that is a module, else of ``PKG``. A package's ``__init__`` importing its own
submodules is an edge like any other; the implicit import of a parent package by its submodule
is not (Python runs the parent first, and that is no cycle between the two modules' code).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = "expectjax"


def module_files(root: Path = ROOT, pkg: str = PKG) -> dict[str, Path]:
    """Dotted module name -> file, for every .py under the package."""
    out = {}
    for p in sorted((root / pkg).rglob("*.py")):
        parts = list(p.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def imports_of(name: str, path: Path, modules: set[str]) -> set[str]:
    """The package modules that ``name`` (at ``path``) imports, anywhere in its code."""
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    found = set()

    def add(target: str) -> None:
        while target and target not in modules:  # a name inside a module: the module itself
            target = target.rpartition(".")[0]
        if target and target != name:
            found.add(target)

    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == PKG or a.name.startswith(PKG + "."):
                    add(a.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not (mod == PKG or mod.startswith(PKG + ".")):
                continue
            for a in node.names:
                sub = f"{mod}.{a.name}"
                add(sub if sub in modules else mod)
    return found


def import_graph(root: Path = ROOT, pkg: str = PKG) -> dict[str, set[str]]:
    files = module_files(root, pkg)
    return {name: imports_of(name, p, set(files)) for name, p in files.items()}


def find_cycle(graph: dict[str, set[str]]):
    """One cycle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1: on the DFS stack, 2: done
    stack: list[str] = []

    def visit(u):
        state[u] = 1
        stack.append(u)
        for v in sorted(graph.get(u, ())):
            if state.get(v) == 1:
                return stack[stack.index(v):] + [v]
            if v not in state:
                c = visit(v)
                if c:
                    return c
        stack.pop()
        state[u] = 2
        return None

    for u in sorted(graph):
        if u not in state:
            c = visit(u)
            if c:
                return c
    return None


def test_graph_sees_lazy_relative_and_from_imports(tmp_path):
    """The walker itself: a cycle closed only by a lazy relative import inside a function is
    found, and so is one through ``from pkg import submodule``."""
    pkg = tmp_path / PKG
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from expectjax import b\n")
    (pkg / "b.py").write_text("def f():\n    from .sub import c\n    return c\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "c.py").write_text("import numpy\n\ndef g():\n    from ..a import thing\n")
    g = import_graph(tmp_path)
    assert g["expectjax.a"] == {"expectjax.b"}
    assert g["expectjax.b"] == {"expectjax.sub.c"}
    assert g["expectjax.sub.c"] == {"expectjax.a"}
    assert find_cycle(g) == ["expectjax.a", "expectjax.b", "expectjax.sub.c", "expectjax.a"]
    (pkg / "sub" / "c.py").write_text("import numpy\n")
    assert find_cycle(import_graph(tmp_path)) is None


def test_no_import_cycle_in_the_package():
    g = import_graph()
    assert "expectjax.run" in g and "expectjax.config" in g  # the walk found the package
    cycle = find_cycle(g)
    if cycle:
        pytest.fail("import cycle: " + " -> ".join(cycle))


def test_parsing_a_config_starts_no_backend_and_imports_no_mjx():
    """Parsing and validating a config (any env name) stays pure: no JAX backend, no MuJoCo."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from expectjax import config\n"
        "c = config.parse(['env=hopper3', 'alpha=0.2,0.3', 'devices=64', 'dr=true'])\n"
        "assert c.devices == '64' and c.alpha == [0.2, 0.3]\n"
        "from jax._src import xla_bridge\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'brax', 'flax', 'optax'))\n"
        "print(xla_bridge.backends_are_initialized(), heavy)\n"
    )
    from cli_helpers import cli_env

    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=cli_env(), capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "False []", res.stdout


def test_the_evaluation_core_stays_pure():
    """expectjax.evaluation.core (the pure evaluator: jax only, no I/O) reaches none of the
    package's file, run-folder or engine-dispatch modules, and imports no file, process or clock
    module of the standard library itself."""
    g = import_graph()
    reached, todo = set(), ["expectjax.evaluation.core"]
    while todo:
        for v in g.get(todo.pop(), ()):
            if v not in reached:
                reached.add(v)
                todo.append(v)
    shell = {"expectjax.io", "expectjax.layout", "expectjax.checkpoint", "expectjax.compile_cache", "expectjax.mujoco_c",
             "expectjax.evaluate", "expectjax.evaluation.runner", "expectjax.run", "expectjax.train", "expectjax.config"}
    assert not reached & shell, sorted(reached & shell)
    tree = ast.parse((ROOT / PKG / "evaluation" / "core.py").read_text())
    names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {(n.module or "").split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert not names & {"os", "io", "sys", "json", "csv", "pathlib", "time", "shutil", "subprocess", "tqdm"}, names


# The layers of the package, bottom up: a module imports only from its own layer or below, so no
# import points up the house (a leaf reads neither the config nor the algorithm registry, the
# core no shell). A new module must be placed here (the test names a module it does not know).
LAYERS = (
    ("leaves", {"expectjax", "expectjax._mjx_import", "expectjax.xla_flags", "expectjax.errors", "expectjax.io",
                "expectjax.layout", "expectjax.choices", "expectjax.keys", "expectjax.losses", "expectjax.replay",
                "expectjax.compile_cache", "expectjax.plots", "expectjax.theory", "expectjax.theory.tabular",
                "expectjax.bandit", "expectjax.networks", "expectjax.memory_plan", "expectjax.sinks"}),
    ("envs and devices", {"expectjax.envs", "expectjax.envs.records", "expectjax.envs.robust", "expectjax.envs.mjx_compat",
                          "expectjax.envs.locomotion", "expectjax.envs.toy", "expectjax.envs.registry",
                          "expectjax.checkpoint", "expectjax.sharding"}),
    ("algorithms", {"expectjax.algos", "expectjax.algos.base", "expectjax.algos.collector", "expectjax.algos.td3",
                    "expectjax.algos.m2td3", "expectjax.algos.sac", "expectjax.mujoco_c"}),
    ("config and the loop", {"expectjax.config", "expectjax.train"}),
    ("evaluation and help", {"expectjax.evaluate", "expectjax.evaluation", "expectjax.evaluation.core",
                             "expectjax.evaluation.runner", "expectjax.cross_engine", "expectjax.helptext"}),
    ("the shell", {"expectjax.run"}),
)


def test_every_module_has_a_layer_and_no_import_points_up():
    g = import_graph()
    level = {m: i for i, (_, mods) in enumerate(LAYERS) for m in mods}
    assert set(g) == set(level), f"modules without a layer: {sorted(set(g) - set(level))}; gone: {sorted(set(level) - set(g))}"
    up = [f"{m} ({LAYERS[level[m]][0]}) imports {t} ({LAYERS[level[t]][0]})"
          for m, targets in g.items() for t in sorted(targets) if level[t] > level[m]]
    assert not up, "imports pointing up the house:\n" + "\n".join(up)


def test_the_leaves_read_neither_the_config_nor_the_registry():
    g = import_graph()
    above = {"expectjax.config", "expectjax.algos", "expectjax.train", "expectjax.run", "expectjax.evaluate"}
    for m in sorted(LAYERS[0][1] | LAYERS[1][1]):
        assert not g[m] & above, (m, sorted(g[m] & above))
