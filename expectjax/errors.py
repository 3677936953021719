"""The package's error types, in one module that imports nothing of the package.

Every command line turns a :class:`ConfigError` (or a subclass) into one line on stderr and exit
code 2 before anything is written; :class:`NonFiniteError` is a run that diverged (exit 3).
"""

from __future__ import annotations

__all__ = ["ConfigError", "MemoryPlanError", "EvalError", "NonFiniteError", "CheckpointLayoutError"]


class ConfigError(ValueError):
    """A bad configuration: the message names the key and what it accepts."""


class MemoryPlanError(ConfigError):
    """The configuration cannot fit in device memory."""


class EvalError(ValueError):
    """Bad evaluation input: the message says what is wrong and what is accepted."""


class NonFiniteError(RuntimeError):
    """A run produced a non-finite loss or parameter."""


class CheckpointLayoutError(ValueError):
    """A checkpoint holds a state of another layout (fields missing or extra)."""
