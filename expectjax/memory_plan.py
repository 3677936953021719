"""The memory plan of a run: the carried state's exact size and an estimate of the update's
workspace, checked against what the device (or ``memory_limit_gb``) offers before anything is
allocated. The shell (``expectjax.run``) calls :func:`plan_memory` on ``jax.eval_shape`` of the
trainer's init, so a run that cannot fit is refused with a line naming what to lower.
"""

from __future__ import annotations

import os

import numpy as np

from expectjax.errors import MemoryPlanError

__all__ = ["available_bytes", "plan_memory"]


def _bytes(tree) -> int:
    import jax

    return int(sum(np.prod(x.shape) * (8 if str(x.dtype).startswith("key") else x.dtype.itemsize)
                   for x in jax.tree_util.tree_leaves(tree)))


def available_bytes(c: Config) -> tuple[int, str]:
    """Memory to plan for: memory_limit_gb, else what the device reports, else host RAM."""
    import jax

    if c.memory_limit_gb is not None:
        return int(c.memory_limit_gb * 2**30), "memory_limit_gb"
    try:
        stats = jax.local_devices()[0].memory_stats() or {}
    except Exception:
        stats = {}
    if "bytes_limit" in stats:
        return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0)), f"{jax.local_devices()[0].device_kind} free memory"
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")), "host RAM"


def plan_memory(c: Config, abstract_state, n_runs: int) -> dict:
    """The state's exact size (from jax.eval_shape, nothing allocated) plus an estimate of the
    update's workspace; raises MemoryPlanError if it cannot fit."""
    replay_b = _bytes(abstract_state.replay)
    env_b = _bytes(abstract_state.env_state)
    total_state = _bytes(abstract_state)
    nets_b = total_state - replay_b - env_b
    width = sum(c.hidden) + 2 * max(c.hidden)
    work_b = n_runs * (c.batch_size * width * 4 * 64 + 4 * nets_b // max(n_runs, 1) // 8)
    estimate = int(1.1 * total_state + work_b)
    avail, source = available_bytes(c)
    plan = {"estimate_bytes": estimate, "replay_bytes": replay_b, "networks_and_optimiser_bytes": nets_b,
            "env_state_bytes": env_b, "workspace_bytes": work_b, "available_bytes": avail, "available_source": source}
    if estimate > 0.9 * avail:
        gib = 2**30
        raise MemoryPlanError(
            f"estimated memory {estimate / gib:.2f} GiB (replay buffers {replay_b / gib:.2f}, networks and "
            f"optimisers {nets_b / gib:.2f}, env states {env_b / gib:.2f}, workspace {work_b / gib:.2f}) exceeds 90% of "
            f"the {avail / gib:.2f} GiB available ({source}) for {n_runs} runs; lower the runs per program "
            f"(seeds, alpha), buffer_size, num_envs or hidden"
        )
    return plan
