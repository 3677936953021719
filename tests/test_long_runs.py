"""Long runs that survive: kill-and-resume equality, corrupt checkpoints, NaN guard, memory plan."""

import json
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cli_helpers import cli, param_bytes
from expectjax import config as config_lib
from expectjax import run

TINY = ["env=pointmass", "steps=3000", "learning_starts=500", "hidden=16,16", "num_envs=4", "chunk_steps=500",
        "ckpt_every=500", "ckpt_keep=3", "buffer_size=5000", "batch_size=32", "progress=false", "tensorboard=false",
        "alpha=0.3,0.4", "seeds=2"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole") / "run"
    r = cli(TINY + [f"out={out}"])
    assert r.returncode == 0, r.stderr[-2000:]
    # stdout is the summary and nothing else (mujoco-mjx prints on stdout at import; see
    # expectjax/_mjx_import.py), so `python -m expectjax.run ... | jq` works
    summary = json.loads((out / "summary.json").read_text())
    assert json.loads(r.stdout) == {k: v for k, v in summary.items() if k != "memory_plan"}, r.stdout[:500]
    return out


def test_kill_and_resume_gives_the_same_parameters(tmp_path, uninterrupted):
    out = tmp_path / "killed"
    r = cli(TINY + [f"out={out}"], kill_after=3)
    assert r.returncode == -9, (r.returncode, r.stderr[-2000:])  # SIGKILL, after the step-1500 checkpoint
    assert not (out / "params").exists()
    r = cli([f"resume={out}"])
    assert r.returncode == 0, r.stderr[-2000:]
    assert "from step 1500" in r.stderr
    assert param_bytes(out) == param_bytes(uninterrupted)  # bit-identical final parameters of all 4 runs
    for folder, here in ((uninterrupted, 3000), (out, 1500)):  # the resume trained the last 1,500 steps per run
        summary = json.loads((folder / "summary.json").read_text())
        assert (summary["steps_per_run"], summary["steps_per_run_this_invocation"]) == (3000, here)
    # the resumed state has the fresh state's signature: its programs load from the session's
    # compilation cache (conftest.py), where the killed run put them, instead of compiling again
    cache = json.loads((out / "summary.json").read_text())["compile_cache"]
    if cache["folder"] is not None:  # EXPECTJAX_COMPILE_CACHE=off runs the suite without one
        assert cache["programs_stored"] == 0 and cache["programs_loaded"] >= 2, cache
    steps = [json.loads(l)["step"] for l in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == [json.loads(l)["step"] for l in (uninterrupted / "metrics.jsonl").read_text().splitlines()]


def test_sigterm_stops_at_a_chunk_boundary_and_resumes_bit_exactly(tmp_path, uninterrupted):
    """SIGTERM (here its test hook, after the second chunk): the chunk finishes, the state is
    checkpointed at that boundary (not at ckpt_every's 500-step grid only), exit 75, no params;
    resume= then ends with the uninterrupted run's parameters."""
    out = tmp_path / "stopped"
    r = cli(TINY + ["ckpt_every=0", f"out={out}"], stop_after=2)
    assert r.returncode == run.STOPPED_EXIT, (r.returncode, r.stderr[-2000:])
    assert "stopped at step 1000 (SIGTERM)" in r.stderr and not (out / "params").exists()
    assert [p.name for p in (out / "checkpoints").iterdir() if p.name.isdigit()] == ["1000"]
    r = cli([f"resume={out}"])
    assert r.returncode == 0, r.stderr[-2000:]
    assert "from step 1000" in r.stderr
    assert param_bytes(out) == param_bytes(uninterrupted)


def test_corrupt_checkpoint_falls_back_to_the_previous(tmp_path, uninterrupted):
    out = tmp_path / "corrupt"
    shutil.copytree(uninterrupted, out)
    ckpts = sorted(int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit())
    assert ckpts[-1] == 3000 and len(ckpts) == 3
    # damage the newest: truncate every array file of its state item
    for f in (out / "checkpoints" / "3000").rglob("*"):
        if f.is_file() and "state" in str(f.relative_to(out / "checkpoints" / "3000")):
            f.write_bytes(b"")
    # and leave a half-written temporary directory as a kill mid-save would
    (out / "checkpoints" / "3500.orbax-checkpoint-tmp-123").mkdir()
    c = config_lib.from_dict({**json.loads((out / "config.json").read_text())})
    s = run.Session(c, out)
    assert s.restore() == ckpts[-2]
    assert s.it * c.train_freq == ckpts[-2]
    rows = [json.loads(l) for l in (out / "metrics.jsonl").read_text().splitlines()]
    assert max(r["step"] for r in rows) == ckpts[-2]
    s.close()


def test_nan_in_one_run_stops_and_names_it(tmp_path, capsys):
    c = config_lib.parse(TINY + [f"out={tmp_path / 'nan'}"])
    out = Path(c.out)
    out.mkdir()
    s = run.Session(c, out)
    s.state, _ = s._chunk(s.state, 0, 5)  # warm-up: fills the replay buffers
    s.it = 5
    s.save_checkpoint()
    s.state = s.state.replace(replay=s.state.replay.replace(rew=s.state.replay.rew.at[2].set(jnp.nan)))  # run 2 only
    with pytest.raises(run.NonFiniteError) as e:
        s.train(progress=False)
    msg = str(e.value)
    assert "run 2 (seed 0, alpha 0.4)" in msg and "run 0" not in msg and "run 1 " not in msg
    assert "at step 1000" in msg and "last good checkpoint is step 500" in msg
    s.close()


def test_memory_plan_refuses_before_allocating(tmp_path, capsys):
    out = tmp_path / "big"
    rc = run.main(["env=pointmass", "buffer_size=2000000", "seeds=50", f"out={out}", "memory_limit_gb=0.5"])
    err = capsys.readouterr().err
    assert rc == 2 and "exceeds" in err and "buffer_size" in err and not out.exists()


def test_memory_plan_counts_the_replay_exactly():
    from expectjax.replay import nbytes
    from expectjax.envs.toy import PointMass
    from expectjax.train import make_train

    c = config_lib.make(env="pointmass", buffer_size=1000, seeds=3)
    tr = make_train(c, PointMass())
    abstract = jax.eval_shape(jax.vmap(tr.init), jnp.stack([jax.random.key(i) for i in range(3)]),
                              tr.hyper([0.3] * 3))
    from expectjax.memory_plan import plan_memory

    plan = plan_memory(c, abstract, 3)
    assert plan["replay_bytes"] == 3 * nbytes(1000, 2, 1) + 3 * 2 * 4  # + ptr and size per run


def test_checkpoint_roundtrip_with_zero_size_leaves(tmp_path):
    """An env without a set carries omega of shape (0,): orbax refuses zero-size arrays."""
    from expectjax.checkpoint import Checkpointer

    state = {"omega": jnp.zeros((3, 0)), "w": jnp.arange(4.0), "key": jax.random.split(jax.random.key(1), 2)}
    ck = Checkpointer(tmp_path / "c")
    ck.save(10, state, {"it": 1})
    step, back, meta = ck.restore_latest(jax.eval_shape(lambda: state))
    assert step == 10 and meta == {"it": 1} and back["omega"].shape == (3, 0)
    np.testing.assert_array_equal(back["w"], state["w"])
    np.testing.assert_array_equal(jax.random.key_data(back["key"]), jax.random.key_data(state["key"]))
    ck.close()


def test_resume_of_a_finished_run_is_a_no_op(tmp_path, uninterrupted):
    out = tmp_path / "done"
    shutil.copytree(uninterrupted, out)
    before = param_bytes(out)
    r = cli([f"resume={out}"])
    assert r.returncode == 0, r.stderr[-2000:]
    assert "from step 3000" in r.stderr and param_bytes(out) == before


def test_checkpoint_of_another_layout_is_refused_naming_the_fields(tmp_path):
    """Leaves are stored under their tree paths: a state that gained, lost or reshaped a field is
    refused with the fields named, never restored into the wrong leaves."""
    from flax import struct

    from expectjax.checkpoint import CheckpointLayoutError, Checkpointer

    @struct.dataclass
    class Old:
        w: jax.Array
        b: jax.Array
        key: jax.Array

    @struct.dataclass
    class New:  # gained `extra`, lost `b`
        w: jax.Array
        extra: jax.Array
        key: jax.Array

    old = Old(w=jnp.arange(6.0).reshape(2, 3), b=jnp.ones(3), key=jax.random.key(3))
    ck = Checkpointer(tmp_path / "c")
    ck.save(5, old, {"it": 5})
    assert (tmp_path / "c" / "5" / "layout").is_dir()
    step, back, _ = ck.restore_latest(jax.eval_shape(lambda: old))  # the same layout restores
    assert step == 5 and isinstance(back, Old)
    np.testing.assert_array_equal(back.w, old.w)
    new = New(w=old.w, extra=jnp.zeros(3), key=old.key)
    with pytest.raises(CheckpointLayoutError) as e:
        ck.restore_latest(jax.eval_shape(lambda: new))
    msg = str(e.value)
    assert "missing fields .extra" in msg and "extra fields .b" in msg and "\n" not in msg
    reshaped = Old(w=jnp.zeros((2, 4)), b=old.b, key=old.key)
    with pytest.raises(CheckpointLayoutError, match=r"changed fields \.w \(saved \(2, 3\) float32, expected \(2, 4\)"):
        ck.restore_latest(jax.eval_shape(lambda: reshaped))
    swapped = {"b": old.b, "w": old.w, "key": old.key}  # same leaves, other structure
    with pytest.raises(CheckpointLayoutError, match=r"missing fields \['b'\], \['key'\], \['w'\]"):
        ck.restore_latest(jax.eval_shape(lambda: swapped))
    shutil.rmtree(tmp_path / "c" / "5" / "layout")  # a step without its layout record: not guessed at
    with pytest.raises(CheckpointLayoutError, match="no layout record"):
        ck.restore_latest(jax.eval_shape(lambda: old))
    ck.close()


def test_resume_refuses_a_checkpoint_of_another_layout(tmp_path, uninterrupted, capsys, monkeypatch):
    out = tmp_path / "other"
    shutil.copytree(uninterrupted, out)
    before = param_bytes(out)
    real = run.Session.abstract_state

    def gained_a_field(self, rows, replicated=False):  # the carried env state gained an info entry
        a = real(self, rows, replicated)
        info = {**a.env_state.info, "new": jax.ShapeDtypeStruct((rows,), jnp.float32)}
        return a.replace(env_state=a.env_state.replace(info=info))

    monkeypatch.setattr(run.Session, "abstract_state", gained_a_field)
    assert run.main([f"resume={out}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("expectjax.run: error: checkpoint step 3000"), err
    assert "missing fields .env_state.info['new']" in err[-1] and "extra fields" not in err[-1], err[-1]
    assert param_bytes(out) == before
