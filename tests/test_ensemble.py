"""Tests of the inverse-dynamics Deep Ensemble."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxplan.nets import MLP, EnsembleConfig, ensemble_loss, make_ensemble, member_losses, predict

OBS, ACT = 3, 2


def _cfg(**kw) -> EnsembleConfig:
    return EnsembleConfig(obs_dim=OBS, action_dim=ACT, hidden=(16, 16), **kw)


def _data(key, n):
    k1, k2 = jax.random.split(key)
    s = jax.random.normal(k1, (n, OBS))
    s_next = s + 0.1 * jax.random.normal(k2, (n, OBS))
    a = jnp.tanh((s_next - s)[:, :ACT] * 5.0)
    return s, s_next, a


def _np_uncertainty(mu, var, kind):
    mu, var = np.asarray(mu, np.float64), np.asarray(var, np.float64)
    m = mu.shape[0]
    mean_mu = mu.sum(0) / m
    epistemic = ((mu - mean_mu) ** 2).sum(0) / m  # population variance
    total = var.sum(0) / m + epistemic
    return (np.sqrt(total) if kind == "std" else total).mean(-1)


M = 4


@pytest.fixture(scope="module")
def nets():
    """(config, ensemble, params, jitted apply) per (head, members), initialised once per module."""
    out = {}
    for head in ("mse", "nll"):
        cfg = _cfg(head=head, members=M)
        ens = make_ensemble(cfg)
        # An "rbg" key compiles the init faster on CPU than the default threefry.
        params = jax.jit(ens.init)(jax.random.key(1, impl="rbg"))
        out[head, M] = (cfg, ens, params, jax.jit(ens.apply))
        # A one-member ensemble is exactly a slice of the stacked parameters.
        cfg1 = cfg.replace(members=1)
        ens1 = make_ensemble(cfg1)
        out[head, 1] = (cfg1, ens1, jax.tree_util.tree_map(lambda x: x[:1], params), jax.jit(ens1.apply))
    return out


def test_init_stacks_members_on_leading_axis():
    ens = make_ensemble(_cfg(members=3))
    shapes = jax.eval_shape(ens.init, jax.random.key(0))
    assert all(leaf.shape[0] == 3 for leaf in jax.tree_util.tree_leaves(shapes))
    assert shapes["params"]["Dense_0"]["kernel"].shape == (3, 2 * OBS, 16)


@pytest.fixture(scope="module")
def data():
    return _data(jax.random.key(0), 256)


@pytest.fixture(scope="module")
def trained(nets, data):
    """MSE and NLL ensembles trained briefly with Adam from the shared init."""
    s, s_next, a = data
    out = {}
    for head in ("mse", "nll"):
        cfg, _, params0, _ = nets[head, M]
        opt = optax.adam(3e-3)

        def step(carry, _, cfg=cfg, opt=opt):
            p, o = carry
            loss, g = jax.value_and_grad(lambda q: ensemble_loss(cfg, q, s, s_next, a))(p)
            upd, o = opt.update(g, o, p)
            return (optax.apply_updates(p, upd), o), loss

        run = jax.jit(lambda c, step=step: jax.lax.scan(step, c, None, length=150))
        (params, _), losses = run((params0, opt.init(params0)))
        out[head] = (cfg, params0, params, np.asarray(losses))
    return out


def test_apply_shapes_and_mse_zero_var(nets, data):
    cfg, ens, params, apply = nets["mse", M]
    assert all(leaf.shape[0] == M for leaf in jax.tree_util.tree_leaves(params))
    s, s_next, _ = data
    mu, var = apply(params, s, s_next)
    assert mu.shape == var.shape == (M, 256, ACT)
    np.testing.assert_array_equal(var, 0.0)
    # Extra leading batch dims pass through.
    mu2, _ = apply(params, s.reshape(16, 16, OBS), s_next.reshape(16, 16, OBS))
    np.testing.assert_allclose(mu2.reshape(M, 256, ACT), mu, atol=1e-6)


def test_vmapped_apply_equals_each_member_alone(nets, data):
    cfg, ens, params, apply = nets["nll", M]
    s, s_next, _ = data
    mu, var = apply(params, s, s_next)
    mlp = MLP(hidden=cfg.hidden, out_dim=2 * ACT)
    x = jnp.concatenate([s, s_next], -1)
    outs = jax.jit(lambda p: jax.lax.map(lambda q: mlp.apply(q, x), p))(params)  # sequential reference
    np.testing.assert_allclose(mu, outs[..., :ACT], atol=1e-5)
    np.testing.assert_allclose(var, jax.nn.softplus(outs[..., ACT:]) + 1e-6, atol=1e-5)


@pytest.mark.parametrize("head", ["mse", "nll"])
def test_members_differ_at_init_and_after_training(trained, data, head):
    cfg, params0, params, losses = trained[head]
    s, s_next, _ = data
    for p in (params0, params):
        mu, _ = make_ensemble(cfg).apply(p, s, s_next)
        for i in range(cfg.members):
            for j in range(i + 1, cfg.members):
                assert not np.allclose(mu[i], mu[j], atol=1e-4)
        kernel = p["params"]["Dense_0"]["kernel"]
        assert not np.allclose(kernel[0], kernel[1])
    assert losses[-1] < losses[0]


def test_training_reduces_every_member_loss(trained, data):
    cfg, params0, params, _ = trained["mse"]
    s, s_next, a = data
    before = member_losses(cfg, params0, s, s_next, a)
    after = member_losses(cfg, params, s, s_next, a)
    assert before.shape == (cfg.members,)
    assert np.all(after < 0.5 * before)
    np.testing.assert_allclose(ensemble_loss(cfg, params, s, s_next, a), after.sum(), rtol=1e-6)


def test_nll_loss_matches_numpy(nets, data):
    cfg, ens, params, apply = nets["nll", M]
    s, s_next, a = data
    mu, var = (np.asarray(v, np.float64) for v in apply(params, s, s_next))
    y = np.asarray(a, np.float64)
    expected = sum((0.5 * np.log(var[m]) + (y - mu[m]) ** 2 / (2 * var[m])).mean() for m in range(M))
    np.testing.assert_allclose(ensemble_loss(cfg, params, s, s_next, a), expected, rtol=1e-5)


def test_nll_variance_floor_under_huge_negative_raw(nets, data):
    cfg, ens, params, apply = nets["nll", M]
    # Push the raw variance outputs (second half of the last layer) to -1e6.
    last = params["params"]["Dense_2"]
    last = dict(last, bias=last["bias"].at[:, ACT:].set(-1e6))
    params = {"params": dict(params["params"], Dense_2=last)}
    s, s_next, a = data
    _, var = apply(params, s, s_next)
    assert np.all(np.asarray(var) >= np.float32(1e-6))
    assert np.all(np.isfinite(np.asarray(ensemble_loss(cfg, params, s, s_next, a))))


@pytest.mark.parametrize("head", ["mse", "nll"])
@pytest.mark.parametrize("kind", ["variance", "std"])
def test_predict_matches_hand_computation(nets, data, head, kind):
    cfg, ens, params, apply = nets[head, M]
    cfg = cfg.replace(uncertainty=kind)
    s, s_next, _ = data
    mu, var = apply(params, s, s_next)
    action, u = predict(cfg, params, s, s_next)
    assert action.shape == (256, ACT) and u.shape == (256,)
    np.testing.assert_allclose(action, np.asarray(mu, np.float64).mean(0), atol=1e-6)
    np.testing.assert_allclose(u, _np_uncertainty(mu, var, kind), rtol=1e-4, atol=1e-7)
    assert np.all(np.asarray(u) > 0)


@pytest.mark.parametrize("head", ["mse", "nll"])
@pytest.mark.parametrize("kind", ["variance", "std"])
def test_single_member(nets, data, head, kind):
    cfg, ens, params, apply = nets[head, 1]
    cfg = cfg.replace(uncertainty=kind)
    s, s_next, a = data
    mu, var = apply(params, s, s_next)
    action, u = predict(cfg, params, s, s_next)
    np.testing.assert_allclose(action, mu[0], atol=1e-7)
    if head == "mse":
        np.testing.assert_array_equal(u, 0.0)
    else:
        expected = np.asarray(var[0]) if kind == "variance" else np.sqrt(np.asarray(var[0]))
        np.testing.assert_allclose(u, expected.mean(-1), rtol=1e-5)
    assert np.isfinite(float(ensemble_loss(cfg, params, s, s_next, a)))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(members=0), "members"),
        (dict(hidden=()), "hidden"),
        (dict(head="gaussian"), "'mse', 'nll'"),
        (dict(uncertainty="entropy"), "'variance', 'std'"),
    ],
)
def test_config_validation(kwargs, match):
    base = dict(obs_dim=OBS, action_dim=ACT)
    with pytest.raises(ValueError, match=match):
        EnsembleConfig(**{**base, **kwargs})


@pytest.mark.parametrize("head", ["mse", "nll"])
def test_member_mask_equals_restacked_subset(nets, data, head):
    """A per-example member mask gives each row the sub-ensemble of its members, as re-stacking them would."""
    cfg, ens, params, apply = nets[head, M]
    s, s_next, _ = data
    subsets = [(0, 2), (1,), tuple(range(M))]
    rows = np.arange(s.shape[0]) % len(subsets)
    mask = np.zeros((s.shape[0], M), np.float32)
    for i, k in enumerate(rows):
        mask[i, list(subsets[k])] = 1.0
    action, u = predict(cfg, params, s, s_next, jnp.asarray(mask))
    for k, ids in enumerate(subsets):
        sub = jax.tree.map(lambda x: x[np.asarray(ids)], params)
        a_ref, u_ref = predict(cfg.replace(members=len(ids)), sub, s, s_next)
        sel = rows == k
        np.testing.assert_allclose(np.asarray(action)[sel], np.asarray(a_ref)[sel], atol=1e-6)
        np.testing.assert_allclose(np.asarray(u)[sel], np.asarray(u_ref)[sel], rtol=1e-4, atol=1e-7)
    a_all, u_all = predict(cfg, params, s, s_next, jnp.ones((M,)))  # one [M] mask for every row
    a_ref, u_ref = predict(cfg, params, s, s_next)
    np.testing.assert_allclose(a_all, a_ref, atol=1e-6)
    np.testing.assert_allclose(u_all, u_ref, rtol=1e-5, atol=1e-8)
    with pytest.raises(ValueError, match="member mask"):
        predict(cfg, params, s, s_next, jnp.ones((M + 1,)))
