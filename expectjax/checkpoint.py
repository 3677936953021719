"""orbax-checkpoint saves of the whole carried training state, and their restore.

The TrainState of all runs (networks, optimiser states, replay buffers, env states, bandit,
PRNG keys, counters) is flattened to its leaves, typed PRNG keys turned into their raw data,
and saved with an orbax ``CheckpointManager`` under ``FOLDER/checkpoints/<step>``. orbax writes
into a temporary directory and renames it when complete, so a kill mid-save leaves no
half-written step that looks finished; a step that is there but does not restore (corrupt,
truncated) is skipped and the previous one is used. The structure is rebuilt from an abstract
state (``jax.eval_shape`` of init), so a restore needs no pickled Python objects.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Checkpointer"]


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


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
        leaves = jax.tree_util.tree_leaves(state)
        # orbax refuses zero-size arrays (e.g. omega of an env without a set): they are rebuilt
        # from the abstract state on restore
        arrays = {f"{i:05d}": (jax.random.key_data(x) if _is_key(x) else x) for i, x in enumerate(leaves) if x.size}
        self.manager.save(
            step,
            args=ocp.args.Composite(state=ocp.args.StandardSave(arrays), meta=ocp.args.JsonSave(meta)),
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
                if callable(abstract_state):
                    meta = self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
                    leaves, treedef = jax.tree_util.tree_flatten(abstract_state(dict(meta)))
                else:
                    leaves, treedef = jax.tree_util.tree_flatten(abstract_state)
                target = {}
                for i, x in enumerate(leaves):
                    sh = getattr(x, "sharding", None)
                    if _is_key(x):
                        x = jax.eval_shape(jax.random.key_data, x)
                    if np.prod(x.shape):
                        target[f"{i:05d}"] = jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sh)
                out = self.manager.restore(
                    step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target), meta=ocp.args.JsonRestore())
                )
                arrays = out["state"]
                restored = []
                for i, x in enumerate(leaves):
                    if not np.prod(x.shape):
                        sh = getattr(x, "sharding", None)
                        zeros = lambda x=x: jnp.zeros(x.shape, x.dtype)  # noqa: E731
                        restored.append(zeros() if sh is None else jax.jit(zeros, out_shardings=sh)())
                        continue
                    a = jnp.asarray(arrays[f"{i:05d}"])
                    if _is_key(x):
                        a = jax.random.wrap_key_data(a)  # the default impl: keys are made with jax.random.key
                    restored.append(a)
                return step, jax.tree_util.tree_unflatten(treedef, restored), dict(out["meta"])
            except Exception as e:  # corrupt or partial: fall back to the previous step
                print(f"expectjax: checkpoint step {step} in {self.directory} does not restore "
                      f"({type(e).__name__}: {str(e)[:200]}); trying the previous one", file=sys.stderr)
        return None

    def close(self) -> None:
        self.manager.close()
