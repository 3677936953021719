"""Actor and critic networks: plain flax modules with ``n_heads`` outputs.

One head is TD3 / ExpectRL; several heads over a shared body are AutoExpectRL (paper, App. C:
a shared [400, 300] body and one final layer per alpha). Twin critics are two independent
parameter sets of the same module, stacked on a leading axis and applied with ``vmap``.

``weight_init`` (the config key ``init``) picks the initial weights of every layer:

* ``"flax"``: flax ``Dense`` defaults, lecun-normal weights (truncated normal, variance
  1/fan_in) and zero biases;
* ``"torch"``: PyTorch ``nn.Linear`` defaults, weights and biases both U(+-1/sqrt(fan_in))
  (variance 1/(3 fan_in)), as in SB3's TD3 (the paper's baseline code) and the M2TD3 reference.

Both give the same parameter tree (``Dense_0``, ...), so checkpoints and the PRNG streams of
the initialisers do not depend on the choice.

``dtype`` (the config key ``compute_dtype``) is the dtype the layers compute in: ``None``
(float32) by default; ``jnp.bfloat16`` runs every matmul and activation in bfloat16 on float32
master weights (flax's ``dtype`` / ``param_dtype``), the outputs cast back to float32.
"""

from __future__ import annotations

from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from expectjax.choices import INITS  # ("flax", "torch")

COMPUTE_DTYPES = {"float32": None, "bfloat16": jnp.bfloat16}  # config key compute_dtype -> the layers' dtype

__all__ = ["Actor", "Critic", "Body", "INITS", "COMPUTE_DTYPES", "dense_kwargs", "init_critics", "apply_critics", "q_per_head"]



def dense_kwargs(init: str, fan_in: int) -> dict:
    """``nn.Dense`` initialiser arguments for a layer with ``fan_in`` inputs under ``init``."""
    if init == "flax":
        return {}
    if init == "torch":
        bound = 1.0 / float(fan_in) ** 0.5

        def uniform(key, shape, dtype=jnp.float32):
            return jax.random.uniform(key, shape, dtype, -bound, bound)

        return dict(kernel_init=uniform, bias_init=uniform)
    raise ValueError(f"init must be one of {', '.join(INITS)}; got {init!r}")


class _Body(nn.Module):
    """The hidden layers, ReLU after each: x (..., in) -> (..., hidden[-1])."""

    hidden: Sequence[int]
    weight_init: str = "flax"
    dtype: Any = None  # the matmuls' and activations' dtype (None: the parameters', float32)

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.relu(nn.Dense(width, dtype=self.dtype, **dense_kwargs(self.weight_init, x.shape[-1]))(x))
        return x


# The shared hidden layers under a public name, for networks built elsewhere (SAC's Gaussian
# actor). The class keeps its name: flax names a submodule after its class (``_Body_0``), and the
# parameter trees, their leaf order and the checkpoints hold that name.
Body = _Body


def _as_float32(x, dtype):
    """The output in float32 where the layers compute in another dtype (tanh, losses in float32)."""
    return x if dtype is None else x.astype(jnp.float32)


class Actor(nn.Module):
    """Deterministic policy: obs (..., obs_dim) -> actions (..., n_heads, act_dim) in [-1, 1]."""

    hidden: Sequence[int]
    act_dim: int
    n_heads: int = 1
    weight_init: str = "flax"  # flax | torch (module docstring)
    dtype: Any = None  # compute dtype of every layer, e.g. jnp.bfloat16; parameters stay float32

    @nn.compact
    def __call__(self, obs):
        h = _Body(self.hidden, self.weight_init, self.dtype)(obs)
        out = nn.Dense(self.n_heads * self.act_dim, dtype=self.dtype, **dense_kwargs(self.weight_init, h.shape[-1]))(h)
        out = _as_float32(out, self.dtype)
        return jnp.tanh(out.reshape(out.shape[:-1] + (self.n_heads, self.act_dim)))


class Critic(nn.Module):
    """Q-network: (obs (..., obs_dim), act (..., act_dim)[, omega (..., d)]) -> values (..., n_heads).

    ``omega`` (M2TD3's omega-conditioned critic) is concatenated raw after the action, as in
    the reference: concat[s, a, omega]."""

    hidden: Sequence[int]
    n_heads: int = 1
    weight_init: str = "flax"  # flax | torch (module docstring)
    dtype: Any = None  # compute dtype of every layer, e.g. jnp.bfloat16; parameters stay float32

    @nn.compact
    def __call__(self, obs, act, omega=None):
        x = [obs, act] if omega is None else [obs, act, omega]
        h = _Body(self.hidden, self.weight_init, self.dtype)(jnp.concatenate(x, axis=-1))
        return _as_float32(nn.Dense(self.n_heads, dtype=self.dtype, **dense_kwargs(self.weight_init, h.shape[-1]))(h), self.dtype)


def init_critics(critic: Critic, key, n_critics: int, obs, act, omega=None):
    """``n_critics`` independent parameter sets stacked on axis 0."""
    keys = jax.random.split(key, n_critics)
    return jax.vmap(lambda k: critic.init(k, obs, act, omega))(keys)


def apply_critics(critic: Critic, params, obs, act):
    """Values of every critic: (n_critics, ..., n_heads)."""
    return jax.vmap(lambda p: critic.apply(p, obs, act))(params)


def q_per_head(critic: Critic, params, obs, acts):
    """Q_d(s, a_d) for head d and its own action: acts (..., n_heads, act_dim) -> (..., n_heads).

    One body pass per head: the heads share the body but not the action input.
    """
    q = jax.vmap(lambda a: critic.apply(params, obs, a), in_axes=-2, out_axes=-2)(acts)  # (..., H, H)
    return jnp.diagonal(q, axis1=-2, axis2=-1)
