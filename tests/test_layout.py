"""One home per concern: the run-folder layout, the atomic writers, the uncertainty-set interface."""

import json

import numpy as np
import pytest

from expectjax import io as xio
from expectjax.layout import RunFolder, run_name, sweep_columns, sweep_columns_of, sweep_label, swept


def test_run_folder_names(tmp_path):
    rf = RunFolder(str(tmp_path))
    assert rf.path == tmp_path
    names = {k: getattr(rf, k).relative_to(tmp_path).as_posix() for k in
             ("config", "runs", "metrics", "evals", "tb", "checkpoints", "params_dir", "summary", "eval_json", "eval_csv")}
    assert names == {"config": "config.json", "runs": "runs.json", "metrics": "metrics.jsonl", "evals": "evals.jsonl",
                     "tb": "tb", "checkpoints": "checkpoints", "params_dir": "params", "summary": "summary.json",
                     "eval_json": "eval.json", "eval_csv": "eval.csv"}
    assert rf.params(3, "seed1_alpha0.3").relative_to(tmp_path).as_posix() == "params/run3_seed1_alpha0.3.msgpack"
    assert not rf.is_run_folder() and rf.read_jsonl(rf.metrics) == []
    rf.config.write_text('{"env": "pointmass"}')
    rf.metrics.write_text('{"step": 1}\n\n{"step": 2}\n')
    assert rf.is_run_folder() and rf.read_config() == {"env": "pointmass"}
    assert [r["step"] for r in rf.read_jsonl(rf.metrics)] == [1, 2]


def test_a_run_row_names_its_swept_key():
    """runs.json's columns: ``alpha`` for an alpha sweep and for none (as folders always had),
    ``hyper`` for a sweep of another key; the readers take either."""
    old = [{"index": 0, "seed": 0, "alpha": 0.3, "name": "seed0_alpha0.3"}, {"index": 0, "seed": 0, "alpha": None, "name": "seed0"}]
    assert [swept(r) for r in old] == [("alpha", 0.3), None] and [sweep_label(r) for r in old] == ["alpha=0.3", None]
    assert [run_name(r["seed"], swept(r)) for r in old] == [r["name"] for r in old]
    assert sweep_columns("alpha", 0.3) == {"alpha": 0.3} and sweep_columns("alpha", None) == {"alpha": None}
    assert sweep_columns(None, None) == {"alpha": None}
    row = sweep_columns("ddpg_tau", 0.02)
    assert row == {"alpha": None, "hyper": {"ddpg_tau": 0.02}} and swept(row) == ("ddpg_tau", 0.02)
    assert sweep_label(row) == "ddpg_tau=0.02" and run_name(1, swept(row)) == "seed1_ddpg_tau0.02"
    assert [sweep_columns_of(r) for r in (*old, {**row, "seed": 1})] == [{"alpha": 0.3}, {"alpha": None}, row]


def test_atomic_writers(tmp_path):
    p = tmp_path / "sub" / "x.json"
    xio.write_json_atomic(p, {"a": np.float32(1.5), "b": np.arange(3), "c": np.int64(2), "d": float("nan")})
    assert p.read_text() == json.dumps({"a": 1.5, "b": [0, 1, 2], "c": 2, "d": float("nan")}, indent=2)
    xio.write_bytes_atomic(p, b"new")
    assert p.read_bytes() == b"new"
    with pytest.raises(TypeError):  # not serialisable: the old file stays whole, no temporary is left
        xio.write_json_atomic(p, {"x": object()})
    assert p.read_bytes() == b"new" and sorted(f.name for f in p.parent.iterdir()) == ["x.json"]


def test_uncertainty_sets_meet_the_protocol():
    from expectjax.envs import UncertaintySetLike, uncertainty_set
    from expectjax.envs.toy import ToySet

    for s in (ToySet(), uncertainty_set("hopper3"), uncertainty_set("hopper")):
        assert isinstance(s, UncertaintySetLike)
        assert len(s.names) == np.asarray(s.reference).shape[0] == np.asarray(s.low).shape[0]
    assert not isinstance(object(), UncertaintySetLike)
    members = {"name", "names", "low", "high", "reference", "grid", "sample", "apply"}
    declared = set(UncertaintySetLike.__annotations__) | {k for k in vars(UncertaintySetLike) if not k.startswith("_")}
    assert declared == members
