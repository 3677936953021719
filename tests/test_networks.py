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


@pytest.mark.parametrize("init", ["flax", "torch"])
def test_bfloat16_compute_keeps_float32_weights_and_stays_close(init):
    """compute_dtype=bfloat16: the same float32 parameters (same tree, same initial values), the
    matmuls in bfloat16, float32 outputs within 3% of the output scale of the float32 network's
    on fixed inputs (measured ~0.5-1%: bfloat16 keeps 8 significant bits)."""
    bf16 = networks.COMPUTE_DTYPES["bfloat16"]
    k = jax.random.split(jax.random.key(3), 3)
    obs, act = jax.random.normal(k[0], (256, OBS)), jax.random.uniform(k[1], (256, ACT), minval=-1.0, maxval=1.0)
    for cls, args, x in [(networks.Actor, (HIDDEN, ACT, 2), (obs,)), (networks.Critic, (HIDDEN, 2), (obs, act))]:
        f32_net, bf16_net = cls(*args, weight_init=init), cls(*args, weight_init=init, dtype=bf16)
        p, p16 = f32_net.init(k[2], *x), bf16_net.init(k[2], *x)
        assert all(a.dtype == jnp.float32 for a in jax.tree_util.tree_leaves(p16))
        assert jax.tree_util.tree_structure(p) == jax.tree_util.tree_structure(p16)
        assert all(np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(p), jax.tree_util.tree_leaves(p16)))
        jaxpr = str(jax.make_jaxpr(bf16_net.apply)(p, *x))
        assert "dot_general" in jaxpr and "bf16[256,400]" in jaxpr  # the first layer's matmul is bfloat16's
        y, y16 = np.asarray(f32_net.apply(p, *x)), bf16_net.apply(p, *x)
        assert y16.dtype == jnp.float32
        err = float(np.max(np.abs(np.asarray(y16) - y)))
        assert 0.0 < err <= 0.03 * float(np.max(np.abs(y))), (cls.__name__, err)


def test_compute_dtype_option():
    assert config_lib.make(env="pointmass").compute_dtype == "float32"
    assert config_lib.make(env="pointmass", compute_dtype="bfloat16").compute_dtype == "bfloat16"
    with pytest.raises(config_lib.ConfigError, match="compute_dtype='float16' is not known; accepted: float32, bfloat16"):
        config_lib.make(env="pointmass", compute_dtype="float16")
    with pytest.raises(config_lib.ConfigError, match="applies to the TD3 family"):
        config_lib.make(env="pointmass", algo="m2td3", compute_dtype="bfloat16")
