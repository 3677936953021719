"""Import ``mujoco.mjx`` with its import-time prints sent to stderr.

mujoco-mjx (3.17 and 4.1 both) prints ``Failed to import warp: ...`` and ``Failed to import
mujoco_warp: ...`` on *stdout* when the optional ``warp`` package is absent (expectjax does not
use MJX's Warp backend). The CLIs' stdout is their JSON result (``python -m expectjax.run ... |
jq``), so the modules that bring in MJX (directly or through Brax) import this first; the
message itself is kept, on stderr.
"""

from __future__ import annotations

import contextlib
import sys

with contextlib.redirect_stdout(sys.stderr):
    import mujoco.mjx  # noqa: F401
