"""The actor and critic layout both sides of the peer comparison share: an MLP as arrays
``W{i}`` (in, out), ``b{i}`` (ReLU between, tanh last for an actor; ``Q{j}_W{i}``, ``Q{j}_b{i}``
per critic), read from an SB3 model (:func:`sb3_actor_weights`, :func:`sb3_critic_weights`; torch
imported when called) or from an engine run folder's parameters (:func:`flax_actor_weights`,
:func:`engine_actors`), and computed in NumPy or JAX (:func:`mlp_actor`, :func:`mlp_critics`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List

import numpy as np


# --------------------------------------------------------------------------- SB3 side
def sb3_actor_weights(model) -> Dict[str, np.ndarray]:
    """The SB3 actor's deterministic path as arrays: W{i} (in, out), b{i} (out,), ReLU between,
    tanh last. TD3: ``actor.mu`` (Linear, ReLU, ..., Linear, Tanh). SAC: ``actor.latent_pi``
    (Linear, ReLU, ...) then the mean head ``actor.mu`` (Linear): the deterministic action is
    ``tanh(mu(latent_pi(obs)))``; the log-std head plays no part in it."""
    import torch

    actor = model.actor
    layers = list(actor.latent_pi) + [actor.mu] if hasattr(actor, "latent_pi") else list(actor.mu)
    return _linear_arrays(layers, "", torch.nn.Linear)


def _linear_arrays(layers, prefix: str, linear) -> Dict[str, np.ndarray]:
    """``{prefix}W{i}`` (in, out) and ``{prefix}b{i}`` of the i-th ``linear`` layer among ``layers``."""
    out, i = {}, 0
    for layer in layers:
        if isinstance(layer, linear):
            out[f"{prefix}W{i}"] = layer.weight.detach().cpu().numpy().T.astype(np.float32)
            out[f"{prefix}b{i}"] = layer.bias.detach().cpu().numpy().astype(np.float32)
            i += 1
    return out


def sb3_critic_weights(model) -> Dict[str, np.ndarray]:
    """The SB3 critics as arrays, for the value-bias diagnostic: ``Q{j}_W{i}`` (in, out),
    ``Q{j}_b{i}`` of critic j (``critic.q_networks[j]``: Linear, ReLU, ..., Linear to 1 output)
    on the input concat[obs, action in [-1, 1]] (ContinuousCritic's ``th.cat([obs, actions])``)."""
    import torch

    out = {}
    for j, q_net in enumerate(model.critic.q_networks):
        out.update(_linear_arrays(q_net, f"Q{j}_", torch.nn.Linear))
    return out


def mlp_critics(weights: Dict[str, np.ndarray], xp=np):
    """The saved critics (:func:`sb3_critic_weights`' layout) as a function (obs [E, obs_dim],
    act [E, act_dim]) -> Q [n_critics, E]."""
    n_critics = len({k.split("_")[0] for k in weights})
    w = {k: xp.asarray(v) for k, v in weights.items()}

    def q(obs, act):
        x = xp.concatenate([xp.asarray(obs, xp.float32), xp.asarray(act, xp.float32)], axis=-1)
        outs = []
        for j in range(n_critics):
            n, h = len([k for k in w if k.startswith(f"Q{j}_W")]), x
            for i in range(n):
                h = h @ w[f"Q{j}_W{i}"] + w[f"Q{j}_b{i}"]
                h = xp.maximum(h, 0.0) if i < n - 1 else h
            outs.append(h[..., 0])
        return xp.stack(outs)

    return q


def mlp_actor(weights: Dict[str, np.ndarray], xp=np):
    """The saved actor as a function obs [E, obs_dim] -> actions [E, act_dim] in [-1, 1], in the
    array module ``xp`` (NumPy, or ``jax.numpy`` for a JAX-traceable policy)."""
    n = len([k for k in weights if k.startswith("W")])
    w = {k: xp.asarray(v) for k, v in weights.items()}

    def policy(obs):
        h = xp.asarray(obs, xp.float32)
        for i in range(n):
            h = h @ w[f"W{i}"] + w[f"b{i}"]
            h = xp.maximum(h, 0.0) if i < n - 1 else xp.tanh(h)
        return h

    return policy


def mlp_actor_numpy(weights: Dict[str, np.ndarray]):
    return mlp_actor(weights, np)


def mlp_actor_jax(weights: Dict[str, np.ndarray]):
    import jax.numpy as jnp

    return mlp_actor(weights, jnp)


# --------------------------------------------------------------------------- engine side
def flax_actor_weights(params) -> Dict[str, np.ndarray]:
    """An engine actor's parameters in the layout of :func:`sb3_actor_weights`: the body's Dense
    layers in order, then the output layer ``Dense_0``, which is the action layer of
    ``expectjax.networks.Actor`` (one head) and the mean head of ``expectjax.algos.sac.GaussianActor``
    (its log-std head, ``Dense_1``, is left out: the deterministic action is ``tanh(mean)``)."""
    p = params["params"] if "params" in params else params
    body = p["_Body_0"]
    layers = [body[f"Dense_{i}"] for i in range(len(body))] + [p["Dense_0"]]
    out = {}
    for i, d in enumerate(layers):
        out[f"W{i}"] = np.asarray(d["kernel"], np.float32)
        out[f"b{i}"] = np.asarray(d["bias"], np.float32)
    return out


def engine_actors(folder: Path) -> List[Dict[str, Any]]:
    """Every run's final actor of an engine run folder (params/run*.msgpack) as weight dicts."""
    from flax import serialization

    from expectjax.layout import RunFolder

    rf = RunFolder(folder)
    out = []
    for r in rf.read_runs():
        d = serialization.msgpack_restore(rf.params(r["index"], r["name"]).read_bytes())
        if int(np.asarray(d.get("head", 0))) != 0:
            raise ValueError("only one-head actors are compared here")
        out.append({"seed": r["seed"], "weights": flax_actor_weights(d["actor"])})
    return out
