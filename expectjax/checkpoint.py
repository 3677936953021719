"""orbax-checkpoint saves of the whole carried training state, and their restore.

The TrainState of all runs (networks, optimiser states, replay buffers, env states, bandit,
PRNG keys, counters) is saved leaf by leaf, each under its tree path
(``jax.tree_util.keystr``: ``.actor['params']['Dense_0']['kernel']``, ``.replay.obs``), typed
PRNG keys turned into their raw data, with an orbax ``CheckpointManager`` under
``FOLDER/checkpoints/<step>``. Beside the arrays, the item ``layout`` records every leaf's path,
shape and dtype; a restore compares it with the state it restores into and refuses a
checkpoint of another layout (a field added, removed or reshaped) with a message naming the
fields, instead of filling the wrong leaves. orbax writes into a temporary directory and
renames it when complete, so a kill mid-save leaves no half-written step that looks finished;
a step that is there but does not read back (corrupt, truncated) is skipped and the previous
one is used. The structure is rebuilt from an abstract state (``jax.eval_shape`` of init), so a
restore needs no pickled Python objects.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from expectjax.errors import CheckpointLayoutError

__all__ = ["Checkpointer", "CheckpointLayoutError", "leaf_layout", "layout_difference"]


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _stored(x):
    """What is stored of a leaf (array or ShapeDtypeStruct): a typed key's raw data, else itself."""
    return jax.eval_shape(jax.random.key_data, x) if _is_key(x) else x


def leaf_layout(state: Any) -> dict[str, dict]:
    """``{tree path: {"shape", "dtype", "key"}}`` of every leaf (arrays or ShapeDtypeStructs),
    in the state's leaf order; shape and dtype are those stored (a key's raw data)."""
    out = {}
    for path, x in jax.tree_util.tree_flatten_with_path(state)[0]:
        st = _stored(x)
        out[jax.tree_util.keystr(path)] = {"shape": [int(d) for d in st.shape], "dtype": str(np.dtype(st.dtype)),
                                           "key": bool(_is_key(x))}
    return out


def _listing(names, n: int = 6) -> str:
    names = list(names)
    return ", ".join(names[:n]) + (f" and {len(names) - n} more" if len(names) > n else "")


def layout_difference(saved: dict, wanted: dict) -> Optional[str]:
    """None when the layouts agree, else one line naming the missing, extra and reshaped fields
    (``saved``: the checkpoint's, ``wanted``: the state restored into)."""
    missing = [k for k in wanted if k not in saved]
    extra = [k for k in saved if k not in wanted]
    changed = [f"{k} (saved {tuple(saved[k]['shape'])} {saved[k]['dtype']}, expected "
               f"{tuple(wanted[k]['shape'])} {wanted[k]['dtype']})"
               for k in wanted if k in saved and (saved[k]["shape"], saved[k]["dtype"], saved[k].get("key"))
               != (wanted[k]["shape"], wanted[k]["dtype"], wanted[k].get("key"))]
    parts = []
    if missing:
        parts.append(f"missing fields {_listing(missing)}")
    if extra:
        parts.append(f"extra fields {_listing(extra)}")
    if changed:
        parts.append(f"changed fields {_listing(changed, 3)}")
    return "; ".join(parts) or None


class Checkpointer:
    def __init__(self, directory: Path, keep: int = 2):
        import orbax.checkpoint as ocp

        self._ocp = ocp
        self.directory = Path(directory).absolute()
        self.manager = ocp.CheckpointManager(
            self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True)
        )

    def save(self, step: int, state: Any, meta: dict) -> None:
        ocp = self._ocp
        # orbax refuses zero-size arrays (e.g. omega of an env without a set): they are rebuilt
        # from the abstract state on restore (the layout still records them)
        arrays = {jax.tree_util.keystr(path): (jax.random.key_data(x) if _is_key(x) else x)
                  for path, x in jax.tree_util.tree_flatten_with_path(state)[0] if x.size}
        self.manager.save(
            step,
            args=ocp.args.Composite(state=ocp.args.StandardSave(arrays), meta=ocp.args.JsonSave(meta),
                                    layout=ocp.args.JsonSave(leaf_layout(state))),
            force=True,
        )
        self.manager.wait_until_finished()

    def steps(self) -> list[int]:
        self.manager.reload()
        return sorted(self.manager.all_steps())

    def restore_latest(self, abstract_state: Any) -> Optional[tuple[int, Any, dict]]:
        """The newest step that restores, as (step, state, meta); None if there is none.

        ``abstract_state``: the state's structure as ``jax.ShapeDtypeStruct`` leaves; a leaf's
        ``sharding`` (if any) is where its array is restored (sharded state: each process reads its
        own shards). It may also be a function ``meta -> abstract state`` (the shape depends on what
        was saved, e.g. the padded run count of a sharded run).
        """
        ocp = self._ocp
        for step in reversed(self.steps()):
            try:
                if not (self.directory / str(step) / "layout").is_dir():
                    raise CheckpointLayoutError(
                        f"checkpoint step {step} in {self.directory} has no layout record (leaves stored by "
                        "position, an older format): it cannot be matched to this version's state; train afresh "
                        "in a new out=")
                got = self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore(),
                                                                         layout=ocp.args.JsonRestore()))
                meta, saved = dict(got["meta"]), dict(got["layout"])
                abstract = abstract_state(meta) if callable(abstract_state) else abstract_state
                diff = layout_difference(saved, leaf_layout(abstract))
                if diff:
                    raise CheckpointLayoutError(
                        f"checkpoint step {step} in {self.directory} holds a state of another layout: {diff}; "
                        "it cannot be restored into this version's state (train afresh in a new out=)")
                flat, treedef = jax.tree_util.tree_flatten_with_path(abstract)
                target = {}
                for path, x in flat:
                    sh = getattr(x, "sharding", None)
                    st = _stored(x)
                    if np.prod(st.shape):
                        target[jax.tree_util.keystr(path)] = jax.ShapeDtypeStruct(st.shape, st.dtype, sharding=sh)
                out = self.manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target)))
                arrays = out["state"]
                restored = []
                for path, x in flat:
                    if not np.prod(x.shape):
                        sh = getattr(x, "sharding", None)
                        zeros = lambda x=x: jnp.zeros(x.shape, x.dtype)  # noqa: E731
                        restored.append(zeros() if sh is None else jax.jit(zeros, out_shardings=sh)())
                        continue
                    a = jnp.asarray(arrays[jax.tree_util.keystr(path)])
                    if _is_key(x):
                        a = jax.random.wrap_key_data(a)  # the default impl: keys are made with jax.random.key
                    restored.append(a)
                return step, jax.tree_util.tree_unflatten(treedef, restored), meta
            except CheckpointLayoutError:
                raise  # a readable checkpoint of another state: refused, never skipped for an older one
            except Exception as e:  # corrupt or partial: fall back to the previous step
                print(f"expectjax: checkpoint step {step} in {self.directory} does not restore "
                      f"({type(e).__name__}: {str(e)[:200]}); trying the previous one", file=sys.stderr)
        return None

    def close(self) -> None:
        self.manager.close()
