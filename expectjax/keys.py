"""How a config key is declared: a dataclass field whose metadata documents it.

Every key of the run configuration (``expectjax.config._Common`` and each algorithm family's
key dataclass in ``expectjax.algos``) is a field made by :func:`key`: its default, one line of
what it does, and where they apply, the values it accepts, the ``algo=`` names that read it
(``only``) and the ``--help`` section it opens. ``--help`` (``expectjax.helptext``), the
enumerated keys' checks (``expectjax.config.validate``) and the refusal of a key set for an
algo that does not read it are derived from that metadata, so a key's facts are written once,
where it is declared.

A leaf module: it imports nothing of the package.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Optional, Sequence, Union

__all__ = ["key", "doc", "accepted", "only", "is_option", "saved_before", "section", "default_of"]

Accepted = Union[Sequence[str], Callable[[], Sequence[str]], None]


def key(default: Any = dataclasses.MISSING, doc: Union[str, Callable[[], str]] = "", *, factory: Optional[Callable[[], Any]] = None,
        accepted: Accepted = None, only: Optional[Sequence[str]] = None, option: bool = False,
        before: Any = dataclasses.MISSING, section: Optional[str] = None):
    """A config key: a dataclass field with its documentation in the metadata.

    ``doc``: one line, what the key does (``--help`` prints it beside the default); or a function
    returning it, for a line naming what is registered at run time (``algo=``'s families).
    ``factory``: a default factory instead of ``default`` (lists).
    ``accepted``: the values an enumerated key takes (a tuple, or a function returning one when
    the values are registered at run time, e.g. the env names); validation refuses others.
    ``only``: the ``algo=`` names, within the family that declares the key, that read it; set
    away from its default for another name of the family, the key is refused.
    ``option``: a common key that only the families listing it in their registry entry's
    ``options`` implement (``compute_dtype``); set away from its default for another family, it
    is refused.
    ``before``: for a key added after run folders were written without it, the value that
    reproduces what those runs did (``expectjax.config.from_dict`` gives it to a saved config
    that lacks the key; a new run gets the default).
    ``section``: the heading of the ``--help`` section this key opens.
    """
    meta = {"doc": doc, "accepted": accepted, "only": tuple(only) if only else None, "option": option,
            "before": before, "section": section}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def doc(f: dataclasses.Field) -> str:
    d = f.metadata.get("doc", "")
    return d() if callable(d) else d


def accepted(f: dataclasses.Field) -> Optional[tuple[str, ...]]:
    """The values an enumerated key accepts (None: any value of its type)."""
    a = f.metadata.get("accepted")
    if a is None:
        return None
    return tuple(a() if callable(a) else a)


def only(f: dataclasses.Field) -> Optional[tuple[str, ...]]:
    return f.metadata.get("only")


def is_option(f: dataclasses.Field) -> bool:
    return bool(f.metadata.get("option"))


def saved_before(f: dataclasses.Field) -> Any:
    """The value of a key for a saved config written before the key existed (MISSING: its default)."""
    return f.metadata.get("before", dataclasses.MISSING)


def section(f: dataclasses.Field) -> Optional[str]:
    return f.metadata.get("section")


def default_of(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default is dataclasses.MISSING else f.default  # type: ignore[misc]
