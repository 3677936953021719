"""Shared, session-scoped compiled programs: every jit below is traced once per test session."""

import atexit
import os
import shutil
import tempfile

# LLVM at -O0 for the test session (and the CLI, notebook and multi-process runs it starts, which
# inherit XLA_FLAGS): the small toy programs most tests build compile in about half the time and
# run a little slower. The HLO is XLA's as usual; the level is LLVM's, and its machine code
# rounds differently in places (a toy run's parameters after 1,000 gradient steps: ~1e-6 from
# the default build's, not bit for bit), so every exact comparison of two runs in the tests is
# between programs built with the same flags. The MJX env tests step their
# programs many times and compile them at XLA's default (envs_fixtures.OPTIMISED).
# Measured (2-core CPU, jax 0.10.2): test_train + test_dr_auto + test_cli + test_update_variants
# 318 s -> 191 s; the toy chunk compiles in 5.1 s instead of 10.3 s, runs in 0.68 s instead of 0.39.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true --xla_backend_optimization_level=0")

# One persistent compilation cache per test session (expectjax/compile_cache.py), in a fresh
# folder so every program's first compile is real: the tests and the CLI, notebook and
# multi-process runs they start share it, so a program compiled once loads in each later
# process (and in-process when rebuilt with the same shapes) instead of compiling again.
# EXPECTJAX_COMPILE_CACHE=off turns it off, a folder reuses that folder.
if "EXPECTJAX_COMPILE_CACHE" not in os.environ:
    os.environ["EXPECTJAX_COMPILE_CACHE"] = tempfile.mkdtemp(prefix="expectjax-test-xla-")
    atexit.register(shutil.rmtree, os.environ["EXPECTJAX_COMPILE_CACHE"], ignore_errors=True)
from expectjax import compile_cache  # noqa: E402  (before jax: expectjax adds its XLA flag first)

_CACHE = compile_cache.resolve()
if _CACHE:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE  # read by jax at import
else:
    os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)

import jax  # noqa: E402
import jax.numpy as jnp
import pytest

from expectjax import config as config_lib
from expectjax.envs.toy import PointMass
from expectjax.train import make_train

TOY = dict(
    env="pointmass", steps=6000, num_envs=4, learning_starts=1000, train_freq=100, gradient_steps=100,
    hidden=[32, 32], buffer_size=10_000, batch_size=64, actor_lr=1e-3, critic_lr=1e-3, chunk_steps=1000,
    init="flax",  # preset=paper's default is init=torch; the toy tests keep flax's layers (their numbers predate it)
)


def toy_config(**kw):
    return config_lib.make(**{**TOY, **kw})


# The suite's one small MJX training program (hopper1, ExpectRL with DR, two slots, tiny nets),
# shared by tests/test_algo_digests.py (its recorded digest) and tests/test_train_mjx.py (the
# training loop on an MJX env): 2 warm-up iterations of 2 transitions, then iterations of 2
# gradient steps. Two runs, seeds 0 and 1 at alpha 0.3, so both files run the same program
# (across xdist workers through the session's compilation cache).
HOPPER1_DR = dict(init="flax", env="hopper1", algo="expectrl", dr=True, num_envs=2, train_freq=2, gradient_steps=2,
                  learning_starts=4, batch_size=8, buffer_size=64, hidden=[8], chunk_steps=2, steps=100)
HOPPER1_RUNS = ([0, 1], [0.3, 0.3])


class Compiled:
    """A trainer with its jitted, vmapped init and chunk, and a trace counter on chunk."""

    def __init__(self, config, env=None):
        self.config = config
        self.env = env or PointMass()
        self.trainer = make_train(config, self.env)
        self.traces = 0

        def chunk(ts, it0, n):
            self.traces += 1
            return self.trainer.chunk(ts, it0, n)

        self.init = jax.jit(jax.vmap(self.trainer.init))
        self.chunk = jax.jit(jax.vmap(chunk, in_axes=(0, None, None)))

    def start(self, seeds, alphas=None):
        keys = jnp.stack([jax.random.key(s) for s in seeds])
        alphas = alphas if alphas is not None else [0.5] * len(seeds)
        return self.init(keys, self.trainer.hyper(alphas))


@pytest.fixture(scope="session")
def hopper1_expectrl_dr():
    from expectjax import envs

    return Compiled(config_lib.make(**HOPPER1_DR), envs.make("hopper1"))


@pytest.fixture(scope="session")
def toy_expectrl():
    return Compiled(toy_config(algo="expectrl"))


@pytest.fixture(scope="session")
def toy_td3():
    return Compiled(toy_config(algo="td3"))


@pytest.fixture(scope="session")
def toy_auto():
    return Compiled(toy_config(algo="auto"))
