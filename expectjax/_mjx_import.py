"""Import ``mujoco.mjx`` (and Brax, which imports it) with its import-time prints on stderr.

mujoco-mjx 3.x prints ``Failed to import warp: ...`` and ``Failed to import mujoco_warp: ...``
on *stdout* when the optional ``warp`` package is absent (expectjax does not use MJX's Warp
backend). The CLIs' stdout is their JSON result (``python -m expectjax.run ... | jq``), so the
modules that bring in MJX import it through here first; the message itself is kept, on stderr.
"""

from __future__ import annotations

import contextlib
import sys

with contextlib.redirect_stdout(sys.stderr):
    import brax.envs.base  # noqa: F401  (imports mujoco.mjx)
    import mujoco.mjx  # noqa: F401
