"""experiments/gpu_campaign.sh sync: what a (remote) call gets back from a queue's folder."""

import json
import os
import subprocess
import tarfile
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "gpu_campaign.sh"


@pytest.fixture
def queue(tmp_path):
    """A finished one-invocation queue: its log, exit status, command (with an out= folder holding
    a finished cell) and one training folder's curves."""
    d, results = tmp_path / "campaign", tmp_path / "results"
    (d / "a" / "hopper" / "td3").mkdir(parents=True)
    (results / "cells" / "hopper" / "td3").mkdir(parents=True)
    (d / "queue.names").write_text("a\n")
    (d / "a.cmd").write_text(f"reproduce.py table=1 envs=hopper out={results} work={d}/a\n")
    (d / "a.log").write_text("trained hopper/td3\n")
    (d / "a.rc").write_text("0\n")
    (d / "a" / "hopper" / "td3" / "metrics.jsonl").write_text(json.dumps({"step": 1000}) + "\n")
    (d / "a" / "hopper" / "td3" / "evals.jsonl").write_text(json.dumps({"step": 1000, "mean": 1.0}) + "\n")
    (d / "a" / "hopper" / "td3" / "checkpoints").mkdir()
    (results / "cells" / "hopper" / "td3" / "cell.json").write_text("{}")
    return d, results


def sync(queue_dir, out, archive=None, *args):
    env = {**os.environ, "CAMPAIGN_DIR": str(queue_dir), "OUT": str(out)}
    if archive is not None:
        env["ARCHIVE"] = archive
    return subprocess.run(["bash", str(SCRIPT), "sync", *args], env=env, capture_output=True, text=True, timeout=60)


def test_sync_copies_results_logs_and_curves(queue, tmp_path):
    d, results = queue
    out = tmp_path / "out"
    r = sync(d, out)
    assert r.returncode == 0, r.stderr
    assert "== a: done rc=0" in r.stdout and "hopper/td3/metrics.jsonl" in r.stdout
    assert (out / "logs" / "a.log").read_text() == "trained hopper/td3\n"
    assert json.loads((out / "training" / "a" / "hopper" / "td3" / "evals.jsonl").read_text())["mean"] == 1.0
    assert (out / str(results).lstrip("/") / "cells" / "hopper" / "td3" / "cell.json").exists()
    assert not list(out.rglob("checkpoints"))


def test_sync_archive_leaves_one_file_with_the_same_content(queue, tmp_path):
    d, results = queue
    plain, packed = tmp_path / "plain", tmp_path / "packed"
    assert sync(d, plain).returncode == 0
    r = sync(d, packed, "1")
    assert r.returncode == 0, r.stderr
    assert [p.name for p in packed.iterdir()] == ["campaign.tgz"]
    with tarfile.open(packed / "campaign.tgz") as t:
        names = {os.path.normpath(m.name) for m in t.getmembers() if m.isfile()}
    assert names == {str(p.relative_to(plain)) for p in plain.rglob("*") if p.is_file()}
    assert "training/a/hopper/td3/metrics.jsonl" in names and "logs/a.log" in names


def test_sync_refuses_bad_arguments(queue, tmp_path):
    d, _ = queue
    for archive, args, word in (("yes", (), "ARCHIVE"), (None, ("soon",), "WAIT_S")):
        r = sync(d, tmp_path / "o", archive, *args)
        assert r.returncode == 2 and word in r.stderr
    r = subprocess.run(["bash", str(SCRIPT), "sync"], env={k: v for k, v in os.environ.items() if k != "OUT"},
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "OUT is not set" in r.stderr


def test_sync_archive_is_written_during_the_wait_and_ends_with_the_queue(queue, tmp_path):
    """While the queue runs, the archive is already there (a call cut mid-wait keeps it); the
    wait ends when the queue does, not at WAIT_S."""
    import time

    d, _ = queue
    (d / "a.rc").unlink()
    (d / "a.started").touch()
    sleeper = subprocess.Popen(["sleep", "120"])
    (d / "queue.pid").write_text(f"{sleeper.pid}\n")
    out = tmp_path / "out"
    env = {**os.environ, "CAMPAIGN_DIR": str(d), "OUT": str(out), "ARCHIVE": "1"}
    t0 = time.time()
    p = subprocess.Popen(["bash", str(SCRIPT), "sync", "100"], env=env, stdout=subprocess.PIPE, text=True)
    try:
        while not (out / "campaign.tgz").exists() and time.time() - t0 < 20:
            time.sleep(0.2)
        assert (out / "campaign.tgz").exists() and p.poll() is None  # written while still waiting
    finally:
        sleeper.kill()
        sleeper.wait()
    stdout, _ = p.communicate(timeout=30)
    assert p.returncode == 0 and time.time() - t0 < 30
    assert "== a: stopped before it finished" in stdout  # started, no exit status, queue gone


def test_queue_outlives_the_starting_session_and_stop_stops_it(tmp_path):
    """What a remote machine does: the command that started the queue returns and every process
    of its session is ended; the queue (its own session) runs on. ``queue.pid`` must name the
    queue itself, so that sync reports it running and waits for it, and stop ends it."""
    import signal
    import time

    d = tmp_path / "campaign"
    fake_py = tmp_path / "fake_python.sh"  # the queue's "python experiments/SCRIPT ...": sleeps
    fake_py.write_text("#!/usr/bin/env bash\necho \"$@\"\nexec sleep 120\n")
    fake_py.chmod(0o755)
    env = {**os.environ, "CAMPAIGN_DIR": str(d), "PY": str(fake_py)}
    starter = subprocess.Popen(["bash", str(SCRIPT), "start", "a", "paper_numbers.py x=1", "b", "paper_numbers.py x=2"],
                               env=env, stdout=subprocess.PIPE, text=True, start_new_session=True)
    stdout, _ = starter.communicate(timeout=30)
    assert starter.returncode == 0 and "queue pid" in stdout
    try:
        os.killpg(starter.pid, signal.SIGKILL)  # the calling session's processes, whatever is left of them
    except ProcessLookupError:
        pass
    qpid = int((d / "queue.pid").read_text())
    assert qpid != starter.pid and os.getsid(qpid) == qpid  # the queue leads its own session
    t0 = time.time()
    while not (d / "a.started").exists() and time.time() - t0 < 10:
        time.sleep(0.05)
    env_out = {**env, "OUT": str(tmp_path / "out")}
    r = subprocess.run(["bash", str(SCRIPT), "sync"], env=env_out, capture_output=True, text=True, timeout=60)
    assert "== a: running" in r.stdout and "== b: queued" in r.stdout, r.stdout
    t0 = time.time()
    r = subprocess.run(["bash", str(SCRIPT), "sync", "3"], env=env_out, capture_output=True, text=True, timeout=60)
    assert time.time() - t0 >= 3 and "== a: running" in r.stdout  # waited for the live queue
    r = subprocess.run(["bash", str(SCRIPT), "stop"], env=env, capture_output=True, text=True, timeout=60)
    assert "stopped the queue" in r.stdout, r.stdout + r.stderr
    t0 = time.time()
    while time.time() - t0 < 10:
        try:
            os.kill(qpid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        pytest.fail("the queue is still alive after stop")
    r = subprocess.run(["bash", str(SCRIPT), "sync"], env=env_out, capture_output=True, text=True, timeout=60)
    assert "== a: stopped before it finished" in r.stdout and "== b: not run (queue stopped)" in r.stdout, r.stdout
