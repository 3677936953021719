"""``python -m expectjax.run --help``: every config key on one line, from where it is declared.

Each line is the key's default (with the TD3 family's reference preset, ``paper``), in brackets
the other families' reference presets where they differ, the key's documentation
(:func:`expectjax.keys.key`'s ``doc``), the ``algo=`` names that read it where only some of its
family's do (``only``), and an enumerated key's accepted values. The common keys come first, in
their sections, then each registered family's own keys (``expectjax.algos``).
"""

from __future__ import annotations

import dataclasses

from expectjax import algos as algos_lib
from expectjax import config as config_lib
from expectjax import keys as keys_lib

__all__ = ["describe_keys"]


def _show(v) -> str:
    return str(v).lower() if isinstance(v, bool) else config_lib._dump(v)


def describe_keys() -> str:
    """Every key on one line, grouped by family (the keys every algo reads first), with the
    values each family's reference preset gives where they differ from the default."""
    families = [(e, config_lib.reference_preset(e)) for e in algos_lib.REGISTRY]
    defaults = {f.name: keys_lib.default_of(f) for f in dataclasses.fields(config_lib.Config)}
    first = {**defaults, **families[0][1]}  # the default algo's family (TD3: preset=paper)

    def line(f: dataclasses.Field) -> str:
        key, value = f.name, first[f.name]
        text = f"  {key}={_show(value)}"
        others = [f"{e.default_preset}: {_show(o[key])}" for e, o in families[1:] if key in o and o[key] != value]
        if others:
            text += f" ({', '.join(others)})"
        doc = keys_lib.doc(f)
        only = keys_lib.only(f)
        if only:
            doc = f"{doc} (algo={'|'.join(only)} only)" if doc else f"algo={'|'.join(only)} only"
        text += f"  {doc}" if doc else ""
        values = keys_lib.accepted(f)
        if values is not None and key != "preset":
            text += f" [accepted: {', '.join(values)}]"
        return text

    out = [f"Keys (default with the TD3 family's preset {families[0][0].default_preset}; in brackets the other "
           "families' reference presets where they differ). With no preset= named, each algo family gets its own: "
           + "; ".join(f"{'|'.join(e.names)} -> preset={e.default_preset}" for e, _ in families) + "."]
    for entry, fields in config_lib.key_fields():
        if entry is None:
            out.append("\nCommon keys (every algo):")
        else:
            sweep = f"; sweeps {entry.sweep.key}= for algo={'|'.join(entry.sweep.names)}" if entry.sweep else ""
            out.append(f"\n{'|'.join(entry.names)} only (expectjax/algos; default preset={entry.default_preset}{sweep}):")
        for f in fields:
            if entry is None and keys_lib.section(f):
                out.append(f" {keys_lib.section(f)}:")
            out.append(line(f))
    return "\n".join(out)
