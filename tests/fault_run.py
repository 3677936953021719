"""``python tests/fault_run.py [--kill-after N] [--stop-after N] KEY=VALUE ...``: ``python -m
expectjax.run KEY=VALUE ...`` with a fault injected at a chunk boundary, for the tests of
checkpointing and resume.

``--kill-after N``: SIGKILL after the N-th chunk's sinks (metrics, checkpoints) ran, as a crash.
``--stop-after N``: after the N-th chunk, the stop request a SIGTERM makes (the run checkpoints
at that boundary and exits with ``expectjax.run.STOPPED_EXIT``).

The faults are two more sinks, appended to the ones ``Session.sinks`` gives; the trainer is
otherwise ``expectjax.run.main`` itself. ``cli_helpers.fault_command`` builds the command line.
"""

from __future__ import annotations

import os
import signal
import sys

from expectjax import run, sinks

FLAGS = ("--kill-after", "--stop-after")


class StopAfterChunks(sinks.Sink):
    """A stop request after this many chunks, as SIGTERM's handler makes it."""

    def __init__(self, n: int):
        self.n, self.seen = n, 0

    def __call__(self, report):
        self.seen += 1
        if self.seen >= self.n:
            sinks.StopFlag.requested = True


class KillAfterChunks(sinks.Sink):
    """SIGKILL after this many chunks, as a crash."""

    def __init__(self, n: int):
        self.n, self.seen = n, 0

    def __call__(self, report):
        self.seen += 1
        if self.seen >= self.n:
            os.kill(os.getpid(), signal.SIGKILL)


def main(argv: list[str]) -> int:
    faults: list = []
    while argv and argv[0] in FLAGS:
        flag, n, argv = argv[0], int(argv[1]), argv[2:]
        faults.append((KillAfterChunks if flag == "--kill-after" else StopAfterChunks)(n))
    sinks = run.Session.sinks

    def with_faults(self, progress):
        return sinks(self, progress) + faults

    run.Session.sinks = with_faults
    return run.main(argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
