"""Tests of the diffusion schedule, loss and sampler (tiny U-Net, K = 5)."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxplan.diffusion import (
    SamplerConfig,
    cosine_beta_schedule,
    diffusion_loss,
    make_diffusion_loss,
    make_sampler,
    make_schedule,
    nfe_per_plan,
    noisy_inputs,
    predict_start_from_noise,
    q_sample,
)
from jaxplan.nets import UnetConfig, make_unet

H, D, K = 8, 3, 5
UCFG = UnetConfig(horizon=H, obs_dim=D, dim=8, dim_mults=(1, 2))


@pytest.fixture(scope="module")
def setup():
    net = make_unet(UCFG)
    # An "rbg" key compiles the init several times faster on CPU than the default threefry.
    params = jax.jit(net.init)(jax.random.key(0, impl="rbg"))
    schedule = make_schedule(K)
    return net, params, schedule


@pytest.fixture(scope="module")
def samplers(setup):
    """Jitted samplers shared across tests: guided (w=1.2), w=0, and unconditional-only."""
    net, _, schedule = setup
    base = SamplerConfig(horizon=H, obs_dim=D, steps=K)

    def uncond_apply(p, x, t, r, m):
        return net.apply(p, x, t, r, jnp.zeros_like(m))

    return dict(
        guided=jax.jit(make_sampler(net.apply, schedule, base)),
        w0=jax.jit(make_sampler(net.apply, schedule, base.replace(guidance_w=0.0))),
        uncond=jax.jit(make_sampler(uncond_apply, schedule, base.replace(guidance_w=None))),
    )


def _toy_windows(key, n):
    """Smooth sinusoid windows in [-1, 1] with random phase and frequency per example and dim."""
    k1, k2 = jax.random.split(key)
    phase = jax.random.uniform(k1, (n, 1, D), maxval=2 * np.pi)
    freq = jax.random.uniform(k2, (n, 1, D), minval=0.3, maxval=0.8)
    return 0.9 * jnp.sin(freq * jnp.arange(H)[None, :, None] + phase)


# --- schedule -------------------------------------------------------------------------------


def test_cosine_schedule_matches_diffuser_reference():
    betas = cosine_beta_schedule(100)
    steps = 101  # the Diffuser code's own construction
    x = np.linspace(0, steps, steps)
    ac = np.cos(((x / steps) + 0.008) / 1.008 * np.pi * 0.5) ** 2
    ac = ac / ac[0]
    ref = np.clip(1 - ac[1:] / ac[:-1], 0, 0.999)
    np.testing.assert_allclose(betas, ref, rtol=1e-10, atol=1e-12)
    assert betas.shape == (100,) and betas.max() == pytest.approx(0.999) and betas.min() > 0


def test_schedule_arrays_are_consistent():
    sch = make_schedule(K)
    assert sch.num_steps == K
    ac = np.cumprod(1 - cosine_beta_schedule(K))  # float64 reference
    np.testing.assert_allclose(sch.alphas_cumprod, ac, rtol=1e-6)
    assert np.all(np.diff(np.asarray(sch.alphas_cumprod)) < 0)
    assert float(sch.posterior_variance[0]) == 0.0
    assert np.all(np.isfinite(np.asarray(sch.posterior_log_variance_clipped)))
    x0 = jax.random.normal(jax.random.key(0), (4, H, D))
    noise = jax.random.normal(jax.random.key(1), x0.shape)
    k = jnp.array([0, 1, 3, 4])
    x_k = q_sample(sch, x0, k, noise)
    np.testing.assert_allclose(predict_start_from_noise(sch, x_k, k, noise), x0, atol=2e-3)


# --- loss -----------------------------------------------------------------------------------


def test_noisy_inputs_inpaint_and_drop_condition():
    """The network input has x0[:, 0] exactly at position 0; keep_mask ~ Bernoulli(1 - p)."""
    sch = make_schedule(K)
    x0 = _toy_windows(jax.random.key(0), 4000)
    x_k, k, noise, keep = jax.jit(noisy_inputs, static_argnums=3)(jax.random.key(1), x0, sch, 0.25)
    np.testing.assert_array_equal(x_k[:, 0], x0[:, 0])
    np.testing.assert_allclose(x_k[:, 1:], q_sample(sch, x0, k, noise)[:, 1:], atol=1e-6)
    assert set(np.unique(np.asarray(keep))) <= {0.0, 1.0}
    assert abs(float(keep.mean()) - 0.75) < 0.03
    k = np.asarray(k)
    assert k.min() == 0 and k.max() == K - 1
    assert np.bincount(k, minlength=K).min() > 0.15 * 4000  # uniform over 0..K-1


def test_loss_ignores_position_zero(setup):
    net, params, sch = setup
    x0 = _toy_windows(jax.random.key(0), 8)
    ret = jnp.ones((8, 1))
    rng = jax.random.key(3)

    def shifted(p, x, t, r, m):  # a prediction that differs only at horizon position 0
        return net.apply(p, x, t, r, m).at[:, 0].add(100.0)

    def pointwise(p, x, t, r, m):  # eps_hat[:, j] depends on x_k[:, j] only
        return p * x

    @jax.jit
    def run(params, x0):
        base = diffusion_loss(net.apply, params, rng, x0, ret, sch, 0.25)
        moved = diffusion_loss(shifted, params, rng, x0, ret, sch, 0.25)
        grad = jax.grad(lambda x: diffusion_loss(pointwise, 2.0, rng, x, ret, sch, 0.25))(x0)
        # The loss is the weighted mean over all elements of (eps_hat - noise)^2.
        x_k, k, noise, keep = noisy_inputs(rng, x0, sch, 0.25)
        manual = jnp.square(net.apply(params, x_k, k, ret, keep) - noise)[:, 1:].sum() / x0.size
        return base, moved, grad, manual

    base, moved, grad, manual = run(params, x0)
    np.testing.assert_allclose(moved, base, rtol=1e-6)
    np.testing.assert_allclose(manual, base, rtol=1e-5)
    # x0[:, 0] reaches the loss only through position 0, so with a per-position network its
    # gradient is exactly zero, while every other position matters.
    np.testing.assert_array_equal(grad[:, 0], 0.0)
    assert np.all(np.abs(np.asarray(grad[:, 1:])).sum(axis=(0, 2)) > 0)


def test_loss_decreases_with_adam(setup):
    net, params, sch = setup
    loss_fn = make_diffusion_loss(net.apply, sch, UCFG.condition_dropout)
    data = _toy_windows(jax.random.key(1), 512)
    returns = data[:, :, 0].mean(axis=1, keepdims=True)
    opt = optax.adam(3e-3)

    def step(carry, key):
        p, o = carry
        k_idx, k_loss = jax.random.split(key)
        idx = jax.random.randint(k_idx, (32,), 0, data.shape[0])
        loss, g = jax.value_and_grad(loss_fn)(p, k_loss, data[idx], returns[idx])
        upd, o = opt.update(g, o, p)
        return (optax.apply_updates(p, upd), o), loss

    run = jax.jit(lambda c, ks: jax.lax.scan(step, c, ks))
    _, losses = run((params, opt.init(params)), jax.random.split(jax.random.key(2), 100))
    losses = np.asarray(losses)
    first, last = losses[:10].mean(), losses[-10:].mean()
    print(f"diffusion loss: first 10 steps {first:.4f}, last 10 steps {last:.4f}")
    assert np.all(np.isfinite(losses))
    assert last < 0.7 * first


# --- sampler --------------------------------------------------------------------------------


@pytest.mark.parametrize("name, batch", [("guided", 3), ("w0", 1)])
def test_sample_shape_and_exact_inpainting(setup, samplers, name, batch):
    _, params, _ = setup
    obs = jax.random.uniform(jax.random.key(4), (batch, D), minval=-1, maxval=1)
    plan = samplers[name](params, jax.random.key(5), obs, 0.9)
    assert plan.shape == (batch, H, D)
    np.testing.assert_array_equal(plan[:, 0], obs)
    assert np.all(np.isfinite(np.asarray(plan)))


def test_scalar_and_vector_target_return_agree(setup, samplers):
    _, params, _ = setup
    obs = jnp.zeros((3, D))
    a = samplers["guided"](params, jax.random.key(5), obs, 0.9)
    b = samplers["guided"](params, jax.random.key(5), obs, jnp.full((3,), 0.9))
    np.testing.assert_array_equal(a, b)


def test_guidance_zero_equals_unconditional(setup, samplers):
    _, params, _ = setup
    obs = jax.random.uniform(jax.random.key(6), (1, D), minval=-1, maxval=1)
    rng = jax.random.key(7)
    w0 = samplers["w0"](params, rng, obs, 5.0)
    unc = samplers["uncond"](params, rng, obs, 5.0)
    # w = 0 runs the denoiser on 2 rows (conditional + unconditional), the unconditional sampler on 1:
    # XLA's CPU kernels may round differently per row count (1.5e-5 on an AMD EPYC), hence 1e-4.
    np.testing.assert_allclose(w0, unc, atol=1e-4)
    # Not vacuous: the guided (w = 1.2) plan from the same noise differs.
    guided = samplers["guided"](params, rng, jnp.concatenate([obs, obs, obs]), 5.0)
    assert not np.allclose(guided[:1], unc, atol=1e-3)


def test_bfloat16_sampling_stays_close_to_float32(setup, samplers):
    """The denoiser in mixed precision (bf16 convs/matmuls, params cast once) gives nearly the same plan."""
    from jaxplan.training import cast_floating, mixed_precision

    net, params, schedule = setup
    bf16 = jax.jit(make_sampler(mixed_precision(net.apply, "bfloat16"), schedule, SamplerConfig(horizon=H, obs_dim=D, steps=K)))
    obs = jax.random.uniform(jax.random.key(8), (2, D), minval=-1, maxval=1)
    p16 = cast_floating(params, jnp.bfloat16)
    assert all(x.dtype == jnp.bfloat16 for x in jax.tree.leaves(p16))
    a = np.asarray(samplers["guided"](params, jax.random.key(9), obs, 0.9))
    b = np.asarray(bf16(p16, jax.random.key(9), obs, 0.9))
    assert b.dtype == np.float32 and np.all(np.isfinite(b))
    np.testing.assert_array_equal(b[:, 0], obs)  # the inpainted first state is exact in either dtype
    other = np.asarray(samplers["guided"](params, jax.random.key(10), obs, 0.9))  # other noise, float32
    diff, spread = np.abs(a - b).mean(), np.abs(a - other).mean()
    print(f"mean |bf16 - f32| {diff:.4f}, mean |f32 - f32 other noise| {spread:.4f}")
    # bf16 really ran (not bit-equal), and from the same noise it lands far closer than other noise does
    assert 0 < diff < 0.2 * spread, (diff, spread)


def test_sampler_matches_numpy_ddpm_loop():
    """Against a hand-written reverse loop, with a fake network whose eps depends on x, k and the mask."""
    sch = make_schedule(K)
    w, temp = 1.2, 0.5
    cfg = SamplerConfig(horizon=H, obs_dim=D, steps=K, guidance_w=w, temperature=temp)

    def fake(p, x, t, r, m):
        return 0.3 * x * (t[:, None, None] + 1.0) / K + 0.2 * m[:, None, None] * r[:, :, None]

    obs = jnp.array([[0.1, -0.2, 0.3]])
    rng = jax.random.key(11)
    plan = jax.jit(make_sampler(fake, sch, cfg))(None, rng, obs, 0.9)

    s = {k: np.asarray(v, np.float64) for k, v in sch._asdict().items()}
    init_rng, steps_rng = jax.random.split(rng)
    x = temp * np.asarray(jax.random.normal(init_rng, (1, H, D)), np.float64)
    x[:, 0] = obs
    keys = jax.random.split(steps_rng, K)
    for i, k in enumerate(range(K - 1, -1, -1)):
        eps_c = 0.3 * x * (k + 1.0) / K + 0.2 * 0.9
        eps_u = 0.3 * x * (k + 1.0) / K
        eps = eps_u + w * (eps_c - eps_u)
        x0 = np.clip(s["sqrt_recip_alphas_cumprod"][k] * x - s["sqrt_recipm1_alphas_cumprod"][k] * eps, -1, 1)
        mean = s["posterior_mean_coef1"][k] * x0 + s["posterior_mean_coef2"][k] * x
        noise = temp * np.asarray(jax.random.normal(keys[i], x.shape), np.float64)
        x = mean + (k > 0) * np.exp(0.5 * s["posterior_log_variance_clipped"][k]) * noise
        x[:, 0] = obs
    np.testing.assert_allclose(plan, x, atol=1e-4)


def test_nfe_accounting():
    cfg = SamplerConfig(horizon=100, obs_dim=11)
    assert nfe_per_plan(cfg) == 200
    assert nfe_per_plan(cfg.replace(guidance_w=None)) == 100


def test_sampler_rejects_mismatched_schedule():
    with pytest.raises(ValueError, match="steps"):
        make_sampler(lambda *a: None, make_schedule(4), SamplerConfig(horizon=H, obs_dim=D, steps=K))
