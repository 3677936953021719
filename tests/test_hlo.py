"""The compiled training program never copies the replay buffer (read from the optimized HLO)."""

import re

import jax
import jax.numpy as jnp
import pytest

from conftest import toy_config
from expectjax import sharding
from expectjax.envs.toy import PointMass
from expectjax.train import make_train

BUFFER = 12_345  # a size no other array of the program has
ALLOWED = {"parameter", "get-tuple-element", "tuple", "scatter", "dynamic-update-slice", "fusion", "bitcast"}


@pytest.mark.parametrize("program", ["jit(vmap(chunk)) donated", "the CLI's sharded chunk"])
def test_replay_buffer_is_updated_in_place_and_never_copied(program):
    tr = make_train(toy_config(algo="expectrl", buffer_size=BUFFER), PointMass())
    keys = jnp.stack([jax.random.key(s) for s in range(2)])
    init = jax.jit(jax.vmap(tr.init))
    state = jax.eval_shape(init, keys, tr.hyper([0.3, 0.3]))
    if program.startswith("jit"):
        chunk = jax.jit(jax.vmap(tr.chunk, in_axes=(0, None, None)), donate_argnums=0)
    else:  # what expectjax.run compiles (one device here)
        mesh = sharding.make_mesh(1)
        chunk = sharding.sharded_chunk(tr, mesh)
        state = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding.row_sharding(mesh)), state)
    hlo = chunk.lower(state, 0, 1).compile().as_text()
    ops = []  # opcode of every instruction whose result has the buffer's length
    for line in hlo.splitlines():
        m = re.match(r"\s*(?:ROOT )?%\S+ = (\S+) ([\w-]+)\(", line)
        if m and re.search(rf"\b{BUFFER}\b", m.group(1)):
            ops.append(m.group(2))
    n_arrays = 5  # obs, act, rew, next_obs, term
    assert ops.count("scatter") + ops.count("dynamic-update-slice") >= n_arrays, ops  # the inserts
    assert not [o for o in ops if o not in ALLOWED], f"buffer-sized ops other than in-place updates: {ops}"
    # at most one (in-place) update fusion per array per program: a copy would add one
    assert ops.count("fusion") <= n_arrays, ops
