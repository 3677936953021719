"""Initial weights of the actor and critic under init=flax and init=torch, layer by layer."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from expectjax import config as config_lib
from expectjax import networks

OBS, ACT, HIDDEN = 17, 6, (400, 300)


def layers(params):
    """[(fan_in, kernel, bias)] of every Dense layer, input to output: the body's, then the head."""
    p = params["params"]
    dense = [p["_Body_0"][f"Dense_{i}"] for i in range(len(p["_Body_0"]))] + [p["Dense_0"]]
    return [(d["kernel"].shape[0], np.asarray(d["kernel"]), np.asarray(d["bias"])) for d in dense]


def nets(init, n_heads=1):
    actor = networks.Actor(HIDDEN, ACT, n_heads, weight_init=init)
    critic = networks.Critic(HIDDEN, n_heads, weight_init=init)
    obs, act = jnp.zeros((OBS,)), jnp.zeros((ACT,))
    return {"actor": actor.init(jax.random.key(0), obs), "critic": critic.init(jax.random.key(1), obs, act)}


def test_layers_are_found_in_order():
    fans = {k: [f for f, _, _ in layers(p)] for k, p in nets("flax").items()}
    assert fans == {"actor": [OBS, 400, 300], "critic": [OBS + ACT, 400, 300]}


@pytest.mark.parametrize("n_heads", [1, 4])
def test_torch_init_is_uniform_in_one_over_sqrt_fan_in(n_heads):
    """nn.Linear: weights and biases U(-1/sqrt(fan_in), 1/sqrt(fan_in)), variance 1/(3 fan_in)."""
    for name, params in nets("torch", n_heads).items():
        for fan_in, k, b in layers(params):
            bound = 1.0 / np.sqrt(fan_in)
            for x in (k, b):
                assert np.abs(x).max() <= bound * (1 + 1e-6), (name, fan_in)
            # the bounds are reached: not a narrower distribution
            assert np.abs(k).max() > 0.98 * bound, (name, fan_in)
            np.testing.assert_allclose(k.var(), bound**2 / 3, rtol=0.05, err_msg=f"{name} kernel fan_in={fan_in}")
            assert abs(k.mean()) < 0.05 * bound
            if b.size >= 300:  # hidden layers' biases: their variance too
                np.testing.assert_allclose(b.var(), bound**2 / 3, rtol=0.25, err_msg=f"{name} bias fan_in={fan_in}")
            assert np.any(b != 0.0)


def test_flax_init_is_lecun_normal_with_zero_biases():
    for name, params in nets("flax").items():
        for fan_in, k, b in layers(params):
            np.testing.assert_allclose(k.var(), 1.0 / fan_in, rtol=0.05, err_msg=f"{name} fan_in={fan_in}")
            # truncated at 2 standard deviations of the untruncated normal (~2.27 sd of the result)
            assert np.abs(k).max() <= 2.3 / np.sqrt(fan_in)
            np.testing.assert_array_equal(b, 0.0)


def test_torch_is_about_1_7x_narrower_than_flax():
    """The issue's size of the difference: lecun-normal sd / torch-uniform sd = sqrt(3)."""
    for name in ("actor", "critic"):
        for (_, kf, _), (_, kt, _) in zip(layers(nets("flax")[name]), layers(nets("torch")[name])):
            np.testing.assert_allclose(kf.std() / kt.std(), np.sqrt(3.0), rtol=0.06)


def test_flax_init_is_the_plain_flax_dense_network():
    """init=flax is bit for bit the network of plain ``nn.Dense`` layers (the same tree, names
    and PRNG streams), so runs made before the option existed are unchanged."""

    class PlainActor(nn.Module):
        @nn.compact
        def __call__(self, obs):
            class _Body(nn.Module):
                @nn.compact
                def __call__(self, x):
                    for w in HIDDEN:
                        x = nn.relu(nn.Dense(w)(x))
                    return x

            out = nn.Dense(ACT)(_Body()(obs))
            return jnp.tanh(out.reshape(out.shape[:-1] + (1, ACT)))

    plain = PlainActor().init(jax.random.key(0), jnp.zeros((OBS,)))
    ours = nets("flax")["actor"]
    assert jax.tree_util.tree_structure(plain) == jax.tree_util.tree_structure(ours)
    for x, y in zip(jax.tree_util.tree_leaves(plain), jax.tree_util.tree_leaves(ours)):
        np.testing.assert_array_equal(x, y)
    torch = nets("torch")["actor"]
    assert jax.tree_util.tree_structure(torch) == jax.tree_util.tree_structure(ours)


def test_init_option_and_presets():
    assert config_lib.make(env="pointmass").init == "torch"  # preset=paper
    assert config_lib.make(env="pointmass", preset="smoke").init == "flax"
    assert config_lib.make(env="pointmass", init="flax").init == "flax"
    assert config_lib.Config().init == "flax"
    with pytest.raises(config_lib.ConfigError, match="init='xavier' is not known; accepted: flax, torch"):
        config_lib.make(env="pointmass", init="xavier")
    with pytest.raises(ValueError, match="init must be one of"):
        networks.dense_kwargs("xavier", 3)
