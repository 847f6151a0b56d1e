"""Tests of the Decision Diffuser temporal U-Net (tiny configs; the full-size net only via eval_shape)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.nets import UnetConfig, count_params, dummy_unet_inputs, make_unet, unet_param_count

TINY = UnetConfig(horizon=8, obs_dim=3, dim=8, dim_mults=(1, 2))


def _torch_style_param_count(cfg: UnetConfig) -> int:
    """Independent count of the reference PyTorch TemporalUnet's parameters, layer by layer."""

    def conv(i, o, k):
        return i * o * k + o

    def lin(i, o):
        return i * o + o

    def c1(i, o):
        return conv(i, o, cfg.kernel_size) + 2 * o  # conv + GroupNorm scale/bias

    def res(i, o, e):
        return c1(i, o) + c1(o, o) + lin(e, o) + (conv(i, o, 1) if i != o else 0)

    dim, e = cfg.dim, cfg.embed_dim
    dims = [cfg.obs_dim] + [dim * m for m in cfg.dim_mults]
    in_out = list(zip(dims[:-1], dims[1:]))
    n = lin(dim, 4 * dim) + lin(4 * dim, dim)
    if cfg.returns_condition:
        n += lin(1, dim) + lin(dim, 4 * dim) + lin(4 * dim, dim)
    for i, (a, b) in enumerate(in_out):
        n += res(a, b, e) + res(b, b, e) + (conv(b, b, 3) if i < len(in_out) - 1 else 0)
    n += 2 * res(dims[-1], dims[-1], e)
    for a, b in reversed(in_out[1:]):
        n += res(2 * b, a, e) + res(a, a, e) + conv(a, a, 4)
    return n + c1(dim, dim) + conv(dim, cfg.obs_dim, 1)


@pytest.fixture(scope="module")
def tiny():
    net = make_unet(TINY)
    # An "rbg" key compiles the init several times faster on CPU than the default threefry.
    params = jax.jit(net.init)(jax.random.key(0, impl="rbg"))
    return net, params, jax.jit(net.apply)


@pytest.mark.parametrize(
    "cfg", [TINY, TINY.replace(horizon=16), TINY.replace(horizon=12, dim_mults=(1, 2, 2)), UnetConfig(obs_dim=17)]
)
def test_output_shape_equals_input_shape(cfg):
    # Shapes only (jax.eval_shape): no compilation, so the full-size config is cheap too.
    net = make_unet(cfg)
    params = jax.eval_shape(net.init, jax.random.key(1))
    x = jax.ShapeDtypeStruct((2, cfg.horizon, cfg.obs_dim), jnp.float32)
    t = jax.ShapeDtypeStruct((2,), jnp.int32)
    r = jax.ShapeDtypeStruct((2, 1), jnp.float32)
    m = jax.ShapeDtypeStruct((2,), jnp.float32)
    out = jax.eval_shape(net.apply, params, x, t, r, m)
    assert out.shape == x.shape and out.dtype == jnp.float32


def test_tiny_forward_is_finite(tiny):
    _, params, apply = tiny
    x = jax.random.normal(jax.random.key(2), (2, TINY.horizon, TINY.obs_dim))
    out = apply(params, x, jnp.array([0, 3]), jnp.ones((2, 1)), jnp.ones(2))
    assert out.shape == x.shape
    assert np.all(np.isfinite(np.asarray(out)))


def test_default_down_up_lengths():
    """H = 100 goes 100 -> 50 -> 25 and back 25 -> 50 -> 100 at the default config (shapes only)."""
    cfg = UnetConfig(obs_dim=11)
    net = make_unet(cfg)
    params = jax.eval_shape(net.init, jax.random.key(0))
    args = dummy_unet_inputs(cfg, batch=1)
    _, state = jax.eval_shape(
        lambda p, *a: net.module.apply(p, *a, capture_intermediates=True, mutable=["intermediates"]), params, *args
    )
    inter = state["intermediates"]
    shape = lambda name: inter[name]["__call__"][0].shape  # noqa: E731
    assert shape("down0_downsample") == (1, 50, 128)
    assert shape("down1_downsample") == (1, 25, 512)
    assert "down2_downsample" not in inter  # no downsample at the last level
    assert shape("mid_res1") == (1, 25, 1024)
    assert shape("up0_upsample") == (1, 50, 512)
    assert shape("up1_upsample") == (1, 100, 128)
    assert shape("final_conv") == (1, 100, 11)


@pytest.mark.parametrize("length", [25, 50])
def test_upsample_is_the_transposed_convolution(length):
    """The up path's nn.Conv(input_dilation=2) computes what nn.ConvTranspose did, with its params."""
    import flax.linen as nn

    up = nn.ConvTranspose(4, (4,), strides=(2,), padding=((2, 2),))
    same = nn.Conv(4, (4,), input_dilation=(2,), padding=((2, 2),))
    x = jax.random.normal(jax.random.key(0), (2, length, 3))
    variables = up.init(jax.random.key(1), x)
    out = up.apply(variables, x)
    assert out.shape == (2, 2 * length, 4)
    np.testing.assert_allclose(same.apply(variables, x), out, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(
    "k, stride, padding, lhs_dil, rhs_dil",
    [(5, 1, "SAME", 1, 1), (1, 1, "SAME", 1, 1), (3, 2, ((1, 1),), 1, 1), (4, 1, ((2, 2),), 2, 1),
     (3, 1, "VALID", 1, 2), (4, 2, "SAME", 1, 1)],
)
def test_conv1d_as_matmul_matches_lax(k, stride, padding, lhs_dil, rhs_dil):
    from jax import lax

    from jaxplan.nets.conv import conv1d_as_matmul

    x = jax.random.normal(jax.random.key(0), (2, 13, 6))
    w = jax.random.normal(jax.random.key(1), (k, 6, 5))
    dn = lax.conv_dimension_numbers(x.shape, w.shape, ("NWC", "WIO", "NWC"))
    args = ((stride,), padding)
    kw = dict(lhs_dilation=(lhs_dil,), rhs_dilation=(rhs_dil,), dimension_numbers=dn,
              precision=lax.Precision.HIGHEST)
    want = lax.conv_general_dilated(x, w, *args, **kw)
    got = conv1d_as_matmul(x, w, *args, **kw)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_conv1d_as_matmul_refuses_what_it_does_not_compute():
    from jaxplan.nets.conv import conv1d_as_matmul

    with pytest.raises(ValueError, match="1-D"):
        conv1d_as_matmul(jnp.zeros((1, 4, 4, 2)), jnp.zeros((3, 3, 2, 2)), (1, 1), "SAME")
    with pytest.raises(ValueError, match="grouped"):
        conv1d_as_matmul(jnp.zeros((1, 4, 2)), jnp.zeros((3, 1, 2)), (1,), "SAME", feature_group_count=2)
    with pytest.raises(ValueError, match="channels"):
        conv1d_as_matmul(jnp.zeros((1, 4, 3)), jnp.zeros((3, 2, 2)), (1,), "SAME")
    with pytest.raises(ValueError, match="conv_impl"):
        make_unet(TINY, conv_impl="cudnn")


def test_matmul_convolutions_give_the_same_unet(tiny):
    """conv_impl="matmul" runs the same parameters to the same noise prediction as "xla"."""
    _, params, apply = tiny
    x = jax.random.normal(jax.random.key(3), (2, TINY.horizon, TINY.obs_dim))
    args = (x, jnp.array([1, 4]), jnp.full((2, 1), 0.5), jnp.array([1.0, 0.0]))
    matmul = make_unet(TINY, conv_impl="matmul")
    shapes = jax.eval_shape(matmul.init, jax.random.key(0))
    assert jax.tree.map(lambda a: a.shape, shapes) == jax.tree.map(lambda a: a.shape, params)
    with jax.default_matmul_precision("highest"):
        np.testing.assert_allclose(matmul.apply(params, *args), apply(params, *args), rtol=1e-4, atol=1e-5)


def test_auto_convolutions_pick_gemms_for_small_gpu_calls_only(tiny):
    """conv_impl="auto": "matmul" on a GPU up to AUTO_MATMUL_MAX_ROWS rows, "xla" above and on other backends."""
    from jaxplan.nets import AUTO_MATMUL_MAX_ROWS, resolve_conv_impl

    assert resolve_conv_impl("auto", 2, "gpu") == "matmul"
    assert resolve_conv_impl("auto", AUTO_MATMUL_MAX_ROWS, "gpu") == "matmul"
    assert resolve_conv_impl("auto", AUTO_MATMUL_MAX_ROWS + 1, "gpu") == "xla"
    assert resolve_conv_impl("auto", 2, "cpu") == "xla" and resolve_conv_impl("auto", 2, "tpu") == "xla"
    assert resolve_conv_impl("matmul", 10**6, "cpu") == "matmul" and resolve_conv_impl("xla", 2, "gpu") == "xla"
    # The same parameters run under "auto"; here (the test's backend) it is the resolved form's output.
    _, params, apply = tiny
    x = jax.random.normal(jax.random.key(3), (2, TINY.horizon, TINY.obs_dim))
    args = (x, jnp.array([1, 4]), jnp.full((2, 1), 0.5), jnp.array([1.0, 0.0]))
    want = make_unet(TINY, conv_impl=resolve_conv_impl("auto", 2, jax.default_backend())).apply(params, *args)
    np.testing.assert_array_equal(make_unet(TINY, conv_impl="auto").apply(params, *args), want)


def test_default_param_count():
    cfg = UnetConfig(obs_dim=11)
    n = unet_param_count(cfg)
    print(f"default U-Net (obs_dim=11) parameters: {n:,}")
    assert 55_000_000 < n < 65_000_000  # the DD hopper model is about 60M
    assert n == _torch_style_param_count(cfg) == 59_732_491


def test_tiny_param_count_matches_reference_layout(tiny):
    _, params, _ = tiny
    assert count_params(params) == _torch_style_param_count(TINY)
    unc = TINY.replace(returns_condition=False)
    assert unet_param_count(unc) == _torch_style_param_count(unc)


def test_keep_mask_controls_return_conditioning(tiny):
    _, params, apply = tiny
    x = jax.random.normal(jax.random.key(3), (2, TINY.horizon, TINY.obs_dim))
    t = jnp.array([1, 4])
    r_lo, r_hi = jnp.zeros((2, 1)), jnp.full((2, 1), 5.0)
    off = jnp.zeros(2)
    np.testing.assert_array_equal(apply(params, x, t, r_lo, off), apply(params, x, t, r_hi, off))
    on = jnp.ones(2)
    assert not np.allclose(apply(params, x, t, r_lo, on), apply(params, x, t, r_hi, on))
    # The mask is per example: dropping example 1 only leaves example 0 conditional.
    mixed = apply(params, x, t, r_hi, jnp.array([1.0, 0.0]))
    np.testing.assert_allclose(mixed[0], apply(params, x, t, r_hi, on)[0], atol=1e-5)
    np.testing.assert_allclose(mixed[1], apply(params, x, t, r_lo, off)[1], atol=1e-5)


def test_unconditional_variant_takes_no_returns():
    cfg = TINY.replace(returns_condition=False)
    net = make_unet(cfg)
    params = jax.eval_shape(net.init, jax.random.key(0))
    assert not any("returns_mlp" in k for k in params["params"])
    out = jax.eval_shape(net.apply, params, jnp.zeros((1, 8, 3)), jnp.array([2]))
    assert out.shape == (1, 8, 3)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(obs_dim=0), "obs_dim"),
        (dict(obs_dim=3, horizon=10), "horizon"),
        (dict(obs_dim=3, dim=12), "groups"),
        (dict(obs_dim=3, dim_mults=()), "dim_mults"),
        (dict(obs_dim=3, condition_dropout=1.0), "condition_dropout"),
    ],
)
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        UnetConfig(**kwargs)


def test_obs_dim_is_required():
    with pytest.raises(TypeError):
        UnetConfig()  # type: ignore[call-arg]


def _conv_flops_lower_bound(cfg: UnetConfig) -> float:
    """2 x MACs of the U-Net's stride-1 convolutions alone (no transposed convs, norms or MLPs)."""
    k = cfg.kernel_size
    dims = [cfg.obs_dim] + [cfg.dim * m for m in cfg.dim_mults]
    in_out = list(zip(dims[:-1], dims[1:]))
    lengths = [cfg.horizon // 2**i for i in range(len(in_out))]

    def res(i, o, length):  # two k-wide convs and a 1x1 residual projection when the widths differ
        return 2 * length * (k * i * o + k * o * o + (i * o if i != o else 0))

    total = sum(res(a, b, lengths[n]) + res(b, b, lengths[n]) for n, (a, b) in enumerate(in_out))
    total += 2 * res(dims[-1], dims[-1], lengths[-1])
    for n, (a, b) in reversed(list(enumerate(in_out))[1:]):
        total += res(2 * b, a, lengths[n]) + res(a, a, lengths[n])
    return float(total + 2 * cfg.horizon * k * cfg.dim * cfg.dim)


def test_forward_flops_count_the_convolutions_and_scale_with_batch():
    # Session 13's H100 counted 10 MFLOP for this 3 GFLOP net (compiled cost analysis misses cuDNN
    # convs, and the uncompiled one reports nothing there); the count now comes from the jaxpr, so it
    # must cover the convs' own work, agree with XLA's CPU estimate and be linear in the batch.
    from jaxplan.nets import unet_forward_flops

    cfg = UnetConfig(obs_dim=11)
    one, eight = unet_forward_flops(cfg, batch=1), unet_forward_flops(cfg, batch=8)
    bound = _conv_flops_lower_bound(cfg)
    assert bound > 1e9
    # XLA skips the zero-padded taps at the sequence ends: 0.5% under this bound at H = 100.
    assert 0.95 * bound <= one <= 1.5 * bound, (one, bound)
    assert eight == pytest.approx(8 * one, rel=0.01)
    net = make_unet(cfg)
    params = jax.eval_shape(net.init, jax.random.key(0))
    xla_cpu = jax.jit(net.apply).lower(params, *dummy_unet_inputs(cfg, 1)).cost_analysis()["flops"]
    assert one == pytest.approx(xla_cpu, rel=0.01)
