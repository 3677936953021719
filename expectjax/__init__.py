"""expectjax: ExpectRL, AutoExpectRL and the M2TD3 robust benchmark as jitted JAX programs.

The top-level package stays import-light: import the submodules you need
(``expectjax.envs``, ``expectjax.train``, ``expectjax.evaluate``, ...).
"""

from expectjax import xla_flags as _xla_flags

_xla_flags.apply()  # before jax starts: XLA:CPU's batched-Cholesky deadlock (see expectjax/xla_flags.py)

__version__ = "0.1.0"
__all__ = ["__version__"]
