"""Runs sharded over devices (shard_map over a "runs" mesh) and over processes (jax.distributed).

The device count of a CPU is fixed when JAX starts (``--xla_force_host_platform_device_count``),
so every configuration runs in a subprocess of its own.

What is asserted, and why not always bit-equality with one device:

* 4 devices vs 1 device: the warm-up chunk (init, random-action collection, replay) is
  bit-identical; once Adam runs, the parameters agree to ~1e-6 and are compared with a stated
  tolerance. Cause (found from XLA's pass dumps, see docs/sharding.md): XLA's algebraic
  simplifier rewrites Adam's bias correction ``mu / (1 - b1**t)`` (a division by a per-run
  broadcast) into ``mu * (1 / (1 - b1**t))`` in the single-device module, but after SPMD
  partitioning (shard_map: num_partitions = 4) only some of those divisions still match the
  pattern: a <= 1 ulp difference per step that training amplifies. XLA CPU reductions also
  vectorise differently for different per-device batch sizes (R runs on 1 device vs R/4 on each).
* Same partition count and per-device batch: bit-identical (kill + resume on 4 devices vs
  uninterrupted; 2 processes x 2 devices vs 1 process x 4 devices).
* Evaluation with the slots sharded: the returns agree to float32 rounding (relative ~3e-7 on
  pointmass), as closely as the unsharded evaluation agrees with itself for another chunk size
  (XLA CPU's code for a batch of slots depends on the batch size and on the partitioning).
"""

import json
import os
import shutil
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from cli_helpers import cli, cli_env, param_bytes
from expectjax import config as config_lib

ROOT = Path(__file__).resolve().parents[1]
BASE = ["env=pointmass", "steps=1500", "learning_starts=500", "hidden=16,16", "num_envs=4", "chunk_steps=500",
        "ckpt_every=500", "ckpt_keep=3", "buffer_size=5000", "batch_size=32", "progress=false", "tensorboard=false"]
SIX = BASE + ["alpha=0.3,0.4", "seeds=3"]  # 6 runs: 8 rows on 4 devices (2 of padding)
THREE = BASE + ["alpha=0.3", "seeds=3"]  # 3 runs: 4 rows on 4 devices (1 of padding); = runs 0..2 of SIX
# 4 vs 1 device after 1000 learning steps of Adam: measured max |diff| ~1e-6 on parameters of scale ~1.5
ATOL = 1e-3


def _extra(n_devices, extra=None):
    """The subprocess's variables: the test session's XLA_FLAGS (conftest.py) with the device count."""
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={n_devices}".strip()
    return {"XLA_FLAGS": flags, **(extra or {})}


def _env(n_devices, extra=None):
    return cli_env(_extra(n_devices, extra))


def _cli(args, n_devices, extra=None, timeout=600, **faults):
    return cli(args, _extra(n_devices, extra), timeout, **faults)


def _train(folder, args, n_devices):
    r = _cli(args + [f"out={folder}"], n_devices)
    assert r.returncode == 0, r.stderr[-3000:]
    return folder


def _param_arrays(folder):
    import jax
    from flax import serialization

    out = {}
    for name, blob in param_bytes(folder).items():
        d = serialization.msgpack_restore(blob)
        out[name] = np.concatenate([np.asarray(x, np.float64).ravel() for x in jax.tree_util.tree_leaves(d)])
    return out


def _rows(folder, name="metrics.jsonl"):
    return [{k: v for k, v in json.loads(l).items() if k != "time"} for l in (Path(folder) / name).read_text().splitlines()]


@pytest.fixture(scope="module")
def one_dev(tmp_path_factory):
    return _train(tmp_path_factory.mktemp("one") / "run", SIX, 1)


@pytest.fixture(scope="module")
def four_dev(tmp_path_factory):
    return _train(tmp_path_factory.mktemp("four") / "run", SIX, 4)


# ------------------------------------------------------------------------------ in one process
HELPERS = textwrap.dedent(r"""
    import json, sys
    from pathlib import Path
    import jax, jax.numpy as jnp, numpy as np
    from jax.sharding import PartitionSpec as P
    from expectjax import config as config_lib, evaluate, run, sharding
    from expectjax.config import ConfigError

    out = {"devices": jax.device_count()}
    out["mesh_all"] = sharding.make_mesh("all").size
    out["mesh_2"] = sharding.make_mesh(2).size
    try:
        sharding.make_mesh(5)
        out["mesh_5"] = "no error"
    except ConfigError as e:
        out["mesh_5"] = str(e)
    out["pad"] = [sharding.pad_count(3, 4), sharding.pad_count(6, 4), sharding.pad_count(8, 4), sharding.pad_count(1, 1)]
    out["pad_index"] = sharding.pad_index(3, 4).tolist()

    # a Session of 6 runs on 4 devices: the compiled chunk has no collective at all
    folder = Path(sys.argv[1])
    folder.mkdir()
    c = config_lib.parse(sys.argv[2:] + [f"out={folder}"])
    s = run.Session(c, folder)
    compiled = s._chunk.lower(s.state, 0, 2).compile()
    hlo = compiled.as_text()
    out["num_partitions_4"] = "num_partitions=4" in hlo
    out["has_while"] = " while(" in hlo
    out["collectives"] = sharding.collectives_in(hlo)
    # the detector itself finds a collective where there is one
    m = sharding.make_mesh("all")
    psum = jax.jit(sharding.shard_map(lambda x: jax.lax.psum(x, "runs"), m, in_specs=P("runs"), out_specs=P()))
    out["psum_found"] = bool(sharding.collectives_in(psum.lower(jnp.zeros(4)).compile().as_text()))
    leaf = jax.tree_util.tree_leaves(s.state)[0]
    out["rows"] = int(leaf.shape[0])
    out["row_sharded"] = leaf.sharding.is_equivalent_to(sharding.row_sharding(s.mesh), leaf.ndim)
    out["addressable_rows"] = int(leaf.addressable_shards[0].data.shape[0])

    # shard_state of the same state held on the host gives the same arrays, with the sharding
    host = jax.device_get(s.state.replace(key=jax.random.key_data(s.state.key)))
    again = sharding.shard_state(host.replace(key=jax.random.wrap_key_data(host.key)), s.mesh)
    out["shard_state_same"] = all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(
        jax.tree_util.tree_leaves(again.replace(key=jax.random.key_data(again.key))),
        jax.tree_util.tree_leaves(host)))

    # checkpoints: the padded state saved sharded and restored with the same shape and sharding
    s.state, _ = compiled(s.state, 0, 2)
    s.it = 2
    s.save_checkpoint()
    saved = jax.device_get(s.state.replace(key=jax.random.key_data(s.state.key)))
    s.state, s.it = None, 0
    out["restored_step"] = s.restore()
    back = s.state
    lb = jax.tree_util.tree_leaves(back)
    out["restored_rows"] = sorted({int(x.shape[0]) for x in lb})
    out["restored_sharded"] = all(x.sharding.is_equivalent_to(sharding.row_sharding(s.mesh), x.ndim) for x in lb)
    out["restored_equal"] = all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(
        jax.tree_util.tree_leaves(jax.device_get(back.replace(key=jax.random.key_data(back.key)))),
        jax.tree_util.tree_leaves(saved)))
    s.close()

    # evaluation: the (point x episode) slots split over the devices give the same returns
    ev = evaluate.make_evaluator(s.env, evaluate.policy_fn(s.trainer))
    actor = jax.tree_util.tree_map(lambda x: np.asarray(x)[:6], saved.learner.actor)
    heads = np.zeros(6, np.int32)
    om = np.concatenate([np.asarray(s.env.uset.grid(5)), np.asarray(s.env.uset.reference)[None]])
    key = jax.random.key(3)
    ref, ch_ref = evaluate.run_slots(ev, actor, heads, om, key, episodes=3, chunk_size=5)
    shd, ch_shd = evaluate.run_slots(ev, actor, heads, om, key, episodes=3, chunk_size=5, mesh=m)
    one = jax.tree_util.tree_map(lambda x: x[0], actor)
    ref1, _ = evaluate.run_slots(ev, one, 0, om, key, episodes=3)
    shd1, _ = evaluate.run_slots(ev, one, 0, om, key, episodes=3, mesh=m)
    out["eval_shapes"] = [list(ref.shape), list(shd.shape)]
    out["eval_chunks"] = [ch_ref, ch_shd]
    ref8, _ = evaluate.run_slots(ev, actor, heads, om, key, episodes=3, chunk_size=8)
    out["eval_rel_diff"] = max(float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0))) for a, b in [(shd, ref), (shd1, ref1)])
    out["eval_rel_diff_chunk_5_vs_8"] = float(np.max(np.abs(ref8 - ref) / np.maximum(np.abs(ref), 1.0)))
    out["eval_varies"] = bool(np.ptp(ref) > 1.0)
    # the value-estimation diagnostic's stats ((R, F, S) per chunk) split over the devices too
    evv = evaluate.make_evaluator(s.env, evaluate.policy_fn(s.trainer), value_fn=evaluate.value_fn(s.trainer), gamma=0.8)
    critic = jax.tree_util.tree_map(lambda x: np.asarray(x)[:6], saved.learner.critic)
    (rv, sv), _ = evaluate.run_slots(evv, (actor, critic), heads, om, key, episodes=3, chunk_size=5)
    (rvs, svs), _ = evaluate.run_slots(evv, (actor, critic), heads, om, key, episodes=3, chunk_size=5, mesh=m)
    rel = lambda a, b: float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0)))  # noqa: E731
    out["value_shapes"] = [list(sv.shape), list(svs.shape)]
    out["value_rel_diff"] = max(rel(rv, ref), rel(rvs, ref), rel(svs, sv))
    print("RESULT " + json.dumps(out))
""")


def test_mesh_padding_hlo_checkpoint_and_eval_in_one_process(tmp_path):
    script = tmp_path / "helpers.py"
    script.write_text(HELPERS)
    r = subprocess.run([sys.executable, str(script), str(tmp_path / "run"), *SIX], cwd=ROOT, env=_env(4),
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(next(l for l in r.stdout.splitlines() if l.startswith("RESULT "))[7:])
    assert out["devices"] == 4 and out["mesh_all"] == 4 and out["mesh_2"] == 2
    assert "devices=5" in out["mesh_5"] and "4 local device" in out["mesh_5"]
    assert out["pad"] == [4, 8, 8, 1] and out["pad_index"] == [0, 1, 2, 2]
    # one program over 4 devices, with its loop, and no cross-device traffic anywhere in it
    assert out["num_partitions_4"] and out["has_while"]
    assert out["collectives"] == [], out["collectives"]
    assert out["psum_found"]
    assert out["rows"] == 8 and out["row_sharded"] and out["addressable_rows"] == 2
    assert out["shard_state_same"]
    assert out["restored_step"] == 200 and out["restored_rows"] == [8]
    assert out["restored_sharded"] and out["restored_equal"]
    assert out["eval_shapes"] == [[6, 6, 3], [6, 6, 3]] and out["eval_chunks"] == [5, 8]
    # float32 rounding only (~3e-7 of a return of ~45), as the unsharded program's own chunk size gives
    assert out["eval_rel_diff"] < 1e-5 and out["eval_rel_diff_chunk_5_vs_8"] < 1e-5 and out["eval_varies"], out
    assert out["value_shapes"] == [[6, 8, 6, 3]] * 2 and out["value_rel_diff"] < 1e-5, out


# ------------------------------------------------------------------------------ the CLI
def test_four_devices_train_the_same_runs_as_one(one_dev, four_dev):
    for f in ("runs.json",):
        assert (one_dev / f).read_text() == (four_dev / f).read_text()
    assert len(json.loads((four_dev / "runs.json").read_text())) == 6  # no padding row
    r1, r4 = _rows(one_dev), _rows(four_dev)
    assert [(r["step"], r["run"]) for r in r1] == [(r["step"], r["run"]) for r in r4]
    assert {r["run"] for r in r4} == set(range(6)) and len(r4) == 6 * 3
    # before learning starts (step 500) the programs agree bit for bit
    assert [r for r in r1 if r["step"] == 500] == [r for r in r4 if r["step"] == 500]
    p1, p4 = _param_arrays(one_dev), _param_arrays(four_dev)
    assert sorted(p1) == sorted(p4) and len(p4) == 6
    for name in p1:  # after Adam: close, not equal (module docstring: XLA rewrites differ)
        np.testing.assert_allclose(p4[name], p1[name], rtol=0, atol=ATOL, err_msg=name)
    names = sorted(p1)  # and the tolerance still tells runs apart
    assert min(np.abs(p1[a] - p1[b]).max() for a in names for b in names if a != b) > 100 * ATOL
    summary = json.loads((four_dev / "summary.json").read_text())
    assert summary["runs"] == 6 and len(summary["final_return"]) == 6
    assert summary["memory_plan"]["devices"] == 4 and summary["memory_plan"]["runs_padded"] == 8
    meta = json.loads((four_dev / "checkpoints" / "1500" / "meta" / "metadata").read_text())
    assert meta == {"it": 15, "runs_padded": 8}


def test_three_runs_on_four_devices(tmp_path, one_dev):
    out = _train(tmp_path / "three", THREE, 4)
    runs = json.loads((out / "runs.json").read_text())
    assert [r["name"] for r in runs] == ["seed0_alpha0.3", "seed1_alpha0.3", "seed2_alpha0.3"]
    rows = _rows(out)
    assert sorted({r["run"] for r in rows}) == [0, 1, 2] and len(rows) == 3 * 3
    p3, p1 = _param_arrays(out), _param_arrays(one_dev)
    assert sorted(p3) == sorted(p1)[:3] == sorted(p for p in p1 if "alpha0.3" in p)
    for name in p3:
        np.testing.assert_allclose(p3[name], p1[name], rtol=0, atol=ATOL, err_msg=name)
    assert list(json.loads((out / "summary.json").read_text())["final_return"]) == [r["name"] for r in runs]
    meta = json.loads((out / "checkpoints" / "1500" / "meta" / "metadata").read_text())
    assert meta["runs_padded"] == 4


def test_kill_and_resume_on_four_devices(tmp_path, four_dev):
    out = tmp_path / "killed"
    r = _cli(SIX + [f"out={out}"], 4, kill_after=2)
    assert r.returncode == -9, (r.returncode, r.stderr[-2000:])
    assert not (out / "params").exists()
    r = _cli([f"resume={out}"], 4)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "from step 1000" in r.stderr
    assert param_bytes(out) == param_bytes(four_dev)  # bit-identical: the same program
    assert _rows(out) == _rows(four_dev)


def test_resume_on_another_device_count_repads(tmp_path, one_dev):
    """Saved with 6 rows (1 device), resumed with 8 (4 devices): re-padded, not skipped."""
    out = tmp_path / "moved"
    shutil.copytree(one_dev, out)
    shutil.rmtree(out / "checkpoints" / "1500")
    shutil.rmtree(out / "params")
    r = _cli([f"resume={out}"], 4)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "from step 1000" in r.stderr and "does not restore" not in r.stderr
    assert _rows(out)[:12] == _rows(one_dev)[:12] and len(_rows(out)) == 18
    pm, p1 = _param_arrays(out), _param_arrays(one_dev)
    assert sorted(pm) == sorted(p1)
    for name in p1:
        np.testing.assert_allclose(pm[name], p1[name], rtol=0, atol=ATOL, err_msg=name)
    meta = json.loads((out / "checkpoints" / "1500" / "meta" / "metadata").read_text())
    assert meta["runs_padded"] == 8


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_match_one_process(tmp_path, four_dev):
    """jax.distributed on localhost: 2 processes x 2 CPU devices = the 4-device mesh of one process."""
    out = tmp_path / "two"
    coord = f"coordinator=127.0.0.1:{_free_port()}"
    procs = [subprocess.Popen([sys.executable, "-m", "expectjax.run", *SIX, f"out={out}", coord, "num_processes=2",
                               f"process_id={i}"], cwd=ROOT, env=_env(2), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in (0, 1)]
    try:
        res = [p.communicate(timeout=600) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, (_, err) in zip(procs, res):
        assert p.returncode == 0, err[-3000:]
    assert "final_return" in res[0][0]  # process 0 reports
    assert param_bytes(out) == param_bytes(four_dev)  # bit-identical to one process with 4 devices
    assert _rows(out) == _rows(four_dev)  # one writer: no duplicated rows
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["num_processes"] == 2 and cfg["process_id"] == 0


# ------------------------------------------------------------------------------ config
def test_devices_and_process_keys_are_validated():
    assert config_lib.parse(["env=pointmass"]).devices == "all"
    assert config_lib.parse(["env=pointmass", "devices=1"]).devices == "1"
    for bad, msg in [("devices=0", "positive integer"), ("devices=two", "positive integer")]:
        with pytest.raises(config_lib.ConfigError, match=msg):
            config_lib.parse(["env=pointmass", bad])
    # the device count is checked when the run starts (parsing starts no JAX backend)
    from expectjax import sharding

    with pytest.raises(config_lib.ConfigError, match="local device"):
        sharding.check_device_count(config_lib.parse(["env=pointmass", "devices=64"]))
    with pytest.raises(config_lib.ConfigError, match="coordinator must be HOST:PORT"):
        config_lib.parse(["env=pointmass", "num_processes=2", "process_id=0", "out=x"])
    with pytest.raises(config_lib.ConfigError, match="process_id must lie"):
        config_lib.parse(["env=pointmass", "coordinator=h:1", "num_processes=2", "process_id=2", "out=x"])
    with pytest.raises(config_lib.ConfigError, match="needs out="):
        config_lib.parse(["env=pointmass", "coordinator=h:1", "num_processes=2", "process_id=1"])
