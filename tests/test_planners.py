"""Planners: DD / Static / Ensemble Action equivalences, saved-NFE counts, compaction."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxplan.envs as envs
from jaxplan.data import fit_normalizer
from jaxplan.diffusion import SamplerConfig, make_sampler, make_schedule
from jaxplan.nets import EnsembleConfig, UnetConfig, make_ensemble, make_unet, predict
from jaxplan.planners import (
    PlannerConfig,
    PlannerParams,
    chunk_sizes_for,
    make_planner,
    sample_where_needed,
    saved_nfe,
)
from toy_env import PointMass

H, K, B, T = 6, 3, 8, 14


@pytest.fixture(scope="module")
def parts():
    env = PointMass()
    ucfg = UnetConfig(horizon=H, obs_dim=3, dim=8, dim_mults=(1, 2))
    unet = make_unet(ucfg)
    sample = make_sampler(unet.apply, make_schedule(K), SamplerConfig(horizon=H, obs_dim=3, steps=K))
    ecfg = EnsembleConfig(obs_dim=3, action_dim=2, members=3, hidden=(16,), head="nll")
    ens = make_ensemble(ecfg)
    data = np.random.default_rng(0).uniform(-2, 2, (500, 3)).astype(np.float32)
    norm = fit_normalizer("gaussian", data)
    params = PlannerParams(unet.init(jax.random.PRNGKey(0)), ens.init(jax.random.PRNGKey(1)), norm, norm)
    return env, sample, ecfg, params


def _run(parts, method, delta=0.0, fractions=(1.0,), members=None):
    env, sample, ecfg, params = parts
    if members is not None:
        ecfg = EnsembleConfig(obs_dim=3, action_dim=2, members=members, hidden=(16,), head="nll")
        params = params._replace(ensemble=make_ensemble(ecfg).init(jax.random.PRNGKey(1)))
    cfg = PlannerConfig(method=method, horizon=H, nfe_per_plan=2 * K, chunk_fractions=fractions)
    policy = make_planner(sample, ecfg, cfg, delta=delta)
    run = envs.make_rollout(env, policy, T, keep_trajectory=True)
    return run(jax.random.PRNGKey(42), B, params)


@pytest.fixture(scope="module")
def runs(parts):
    out = {"dd": _run(parts, "dd"), "static": _run(parts, "static")}
    # One EA batch holding delta = 0, +inf and two intermediate thresholds, two episodes each.
    deltas = jnp.array([0.0, 0.0, jnp.inf, jnp.inf, 0.02, 0.02, 0.2, 0.2])
    out["ea"] = _run(parts, "ensemble_action", delta=deltas)
    out["ea_compact"] = _run(parts, "ensemble_action", delta=deltas, fractions=(0.25, 0.5))
    return out


def test_delta_zero_is_dd(runs):
    dd, ea = runs["dd"], runs["ea"]
    for i in (0, 1):
        np.testing.assert_array_equal(ea.trajectory["actions"][:, i], dd.trajectory["actions"][:, i])
        assert float(ea.returns[i]) == float(dd.returns[i])
    assert np.all(np.asarray(dd.policy_state.replans) == T)
    assert np.all(np.asarray(saved_nfe(dd.policy_state)) == 0)


def test_delta_inf_is_static(runs):
    st, ea = runs["static"], runs["ea"]
    for i in (2, 3):
        np.testing.assert_array_equal(ea.trajectory["actions"][:, i], st.trajectory["actions"][:, i])
        assert int(ea.policy_state.replans[i]) == int(st.policy_state.replans[i])


def test_static_saved_nfe_hand_count(runs):
    # A plan of H states yields H - 1 actions: replans at steps 0, 5, 10 of 14 -> 3 replans.
    ps = runs["static"].policy_state
    np.testing.assert_array_equal(ps.replans, 3)
    np.testing.assert_array_equal(ps.steps, T)
    np.testing.assert_allclose(saved_nfe(ps), 1 - 3 / 14, rtol=1e-6)
    # 3 steps needed plans, each sampling all B rows in one call.
    assert int(ps.sampler_calls) == 3 and int(ps.sampler_rows) == 3 * B


def test_thresholds_order_replanning(runs):
    r = np.asarray(runs["ea"].policy_state.replans)
    assert r[0] == T and r[2] == 3
    assert T >= r[4] >= r[6] >= 3


def test_compaction_equals_full_batch(runs):
    a, b = runs["ea"], runs["ea_compact"]
    # Same decisions exactly. Values up to rounding: a chunk samples its episodes in a smaller batch,
    # which XLA's CPU kernels may round differently (1e-5 on an AMD EPYC), and the closed loop grows
    # that (1.4e-3 by step 9 there); an episode's plan scattered to the wrong slot would differ by O(1).
    np.testing.assert_array_equal(a.policy_state.replans, b.policy_state.replans)
    np.testing.assert_allclose(a.trajectory["actions"][:1], b.trajectory["actions"][:1], atol=1e-4)  # first plans
    np.testing.assert_allclose(a.trajectory["actions"], b.trajectory["actions"], atol=1e-2)
    np.testing.assert_allclose(a.policy_state.plan, b.policy_state.plan, atol=1e-2)
    # Smaller chunks sampled fewer rows in total.
    assert int(b.policy_state.sampler_rows) < int(a.policy_state.sampler_rows)
    assert int(b.policy_state.sampler_rows) >= int(np.sum(b.policy_state.replans))


def test_per_episode_target_returns_plan_as_the_configs_do(parts, runs):
    """PlannerParams.target_return [B]: each episode plans as a planner configured with its own target (one batch)."""
    env, sample, ecfg, params = parts
    deltas = jnp.array([0.0, 0.0, jnp.inf, jnp.inf, 0.02, 0.02, 0.2, 0.2])  # as runs["ea"] (target 0.9)
    targets = np.array([0.3, 0.3, 0.9, 0.9, 0.3, 0.3, 0.9, 0.9], np.float32)

    def run(target, params_):
        cfg = PlannerConfig(method="ensemble_action", horizon=H, nfe_per_plan=2 * K, chunk_fractions=(1.0,), target_return=target)
        return envs.make_rollout(env, make_planner(sample, ecfg, cfg), T, keep_trajectory=True)(jax.random.PRNGKey(42), B, params_)

    low = run(0.3, params._replace(delta=deltas))
    mixed = run(0.9, params._replace(delta=deltas, target_return=jnp.asarray(targets)))  # the config's 0.9 is overridden
    high = runs["ea"]
    assert not np.allclose(low.trajectory["actions"][:, :2], high.trajectory["actions"][:, :2], atol=1e-3)  # the target matters
    for i, t in enumerate(targets):
        ref = low if t == 0.3 else high
        np.testing.assert_array_equal(mixed.policy_state.replans[i], ref.policy_state.replans[i])
        np.testing.assert_allclose(mixed.trajectory["actions"][:, i], ref.trajectory["actions"][:, i], atol=1e-4)


def test_single_member_always_replans(parts):
    res = _run(parts, "ensemble_action", delta=1e9, members=1)
    np.testing.assert_array_equal(res.policy_state.replans, T)


def test_member_masks_run_every_subset_in_one_batch(parts):
    """Per-episode member masks (the ensemble-size ablation's one batch) act and decide as the re-stacked sub-ensembles."""
    env, sample, ecfg, params = parts
    cfg = PlannerConfig(method="ensemble_action", horizon=H, nfe_per_plan=2 * K, chunk_fractions=(1.0,))
    subsets = [(0, 1, 2), (0, 1), (2,), (1, 2)]
    masks = np.zeros((len(subsets), 3), np.float32)
    for k, ids in enumerate(subsets):
        masks[k, list(ids)] = 1.0
    per = B // len(subsets)
    key = jax.random.PRNGKey(42)
    deltas = jnp.repeat(jnp.array([0.02, 0.02, 1e9, 1e9]), per)  # the last two subsets: never replan by u
    params = params._replace(delta=deltas)

    def run(ecfg_, params_):
        roll = envs.make_rollout(env, make_planner(sample, ecfg_, cfg), T, keep_trajectory=True)
        return roll(key, B, params_, repeats=len(subsets))

    from ablation_ensemble import run_subsets  # the ablation script's one batch

    masked = run_subsets(env, make_planner(sample, ecfg, cfg), params, masks, per, T, seed=42)  # [subsets, per]
    full = run(ecfg, params)
    two = ecfg.replace(members=2)
    pair = run(two, params._replace(ensemble=jax.tree.map(lambda x: x[np.array([0, 1])], params.ensemble)))
    rows = lambda k: slice(k * per, (k + 1) * per)  # noqa: E731
    for k, ref in ((0, full), (1, pair)):  # the masked rows' episodes are the re-stacked ensembles' own
        np.testing.assert_allclose(masked["returns"][k], np.asarray(ref.returns)[rows(k)], rtol=1e-5)
        np.testing.assert_array_equal(masked["replans"][k], np.asarray(ref.policy_state.replans)[rows(k)])
    rep, steps = masked["replans"], masked["steps"]
    np.testing.assert_array_equal(rep[2], steps[2])  # one member replans every step (DD) whatever delta
    assert np.all(rep[3] < steps[3])  # two members at the same delta keep their plans
    with pytest.raises(ValueError, match="at least one member"):
        run_subsets(env, make_planner(sample, ecfg, cfg), params, np.zeros((1, 3)), per, T)


def test_planner_from_models_puts_delta_in_the_params(parts):
    """One compiled rollout serves any threshold: delta travels in params, not in the policy."""
    from types import SimpleNamespace

    from jaxplan.planners.build import LoadedModels, planner_from_models

    _, _, ecfg, params = parts
    dcfg = SimpleNamespace(horizon=H, obs_dim=3, diffusion_steps=K, unet_config=UnetConfig(horizon=H, obs_dim=3, dim=8, dim_mults=(1, 2)))
    models = LoadedModels(dcfg, SimpleNamespace(ensemble_config=ecfg), params)
    policy, p_inf = planner_from_models(models, "ensemble_action", delta=float("inf"), chunk_fractions=(1.0,))
    assert p_inf.delta.dtype == jnp.float32 and float(p_inf.delta) == float("inf")
    _, p_dd = planner_from_models(models, "dd")
    assert p_dd.delta is None  # DD and Static read no threshold
    run = envs.make_rollout(PointMass(), policy, T)  # one policy, so one compiled program, two thresholds
    never, always = run(jax.random.PRNGKey(42), 2, p_inf), run(jax.random.PRNGKey(42), 2, p_inf._replace(delta=jnp.float32(0.0)))
    np.testing.assert_array_equal(never.policy_state.replans, 3)  # static: a plan every H - 1 steps
    np.testing.assert_array_equal(always.policy_state.replans, T)  # delta 0: DD


def test_denoiser_options_keep_the_checkpoint(parts):
    """conv_impl and sample_dtype change how the U-Net computes, not what it predicts (or its params)."""
    from types import SimpleNamespace

    from jaxplan.planners.build import LoadedModels, denoiser, planner_from_models

    _, _, ecfg, params = parts
    ucfg = UnetConfig(horizon=H, obs_dim=3, dim=8, dim_mults=(1, 2))
    x = jax.random.normal(jax.random.PRNGKey(3), (4, H, 3))
    t, r, m = jnp.array([0, 1, 2, 2]), jnp.full((4, 1), 0.9), jnp.array([1.0, 1.0, 0.0, 1.0])
    out = {}
    for impl, dtype in (("xla", "float32"), ("matmul", "float32"), ("xla", "bfloat16")):
        apply, p = denoiser(ucfg, params.unet, impl, dtype)
        assert all(leaf.dtype == jnp.dtype(dtype) for leaf in jax.tree.leaves(p))
        out[impl, dtype] = np.asarray(jax.jit(apply)(p, x, t, r, m))
        assert out[impl, dtype].dtype == np.float32  # float32 comes out whatever the operands
    assert denoiser(ucfg, params.unet)[1] is params.unet  # the default returns the params unchanged
    ref = out["xla", "float32"]
    np.testing.assert_allclose(out["matmul", "float32"], ref, atol=1e-4)  # float sums reassociated
    err = np.abs(out["xla", "bfloat16"] - ref).mean()
    assert 0 < err < 0.05 * np.abs(ref).mean()  # bf16 operands: close, but not the float32 numbers
    with pytest.raises(ValueError, match="sample_dtype"):
        denoiser(ucfg, params.unet, "xla", "float16")
    with pytest.raises(ValueError, match="conv_impl"):
        denoiser(ucfg, params.unet, "fft")
    dcfg = SimpleNamespace(horizon=H, obs_dim=3, diffusion_steps=K, unet_config=ucfg)
    _, p16 = planner_from_models(LoadedModels(dcfg, SimpleNamespace(ensemble_config=ecfg), params), "dd", sample_dtype="bfloat16")
    assert {leaf.dtype for leaf in jax.tree.leaves(p16.unet)} == {jnp.dtype("bfloat16")}
    assert p16.ensemble is params.ensemble  # the ensemble stays float32


def test_no_need_runs_no_denoiser():
    calls = []

    def fake_sample(keys, rows):
        calls.append(rows.shape[0])  # trace-time record of the chunk sizes compiled
        return rows * 0 + 7.0

    f = jax.jit(lambda need, x: sample_where_needed(fake_sample, need, jax.random.split(jax.random.PRNGKey(0), 8), x, x, (2, 8)))
    x = jnp.arange(8.0)[:, None] * jnp.ones((1, 3))
    out, n_calls, rows = f(jnp.zeros(8, bool), x)
    assert int(n_calls) == 0 and int(rows) == 0
    np.testing.assert_array_equal(out, x)
    need = jnp.array([0, 1, 0, 0, 1, 1, 0, 0], bool)
    out, n_calls, rows = f(need, x)
    assert int(n_calls) == 1 and int(rows) == 8  # 3 rows: the smallest chunk covering them is 8
    np.testing.assert_array_equal(np.asarray(out)[np.asarray(need)], 7.0)
    np.testing.assert_array_equal(np.asarray(out)[~np.asarray(need)], np.asarray(x)[~np.asarray(need)])
    out, n_calls, rows = f(jnp.ones(8, bool), x)
    assert int(n_calls) == 1 and int(rows) == 8
    out, n_calls, rows = f(jnp.arange(8) == 3, x)
    assert int(n_calls) == 1 and int(rows) == 2  # one row: one chunk of 2
    g = jax.jit(lambda need, x: sample_where_needed(fake_sample, need, jax.random.split(jax.random.PRNGKey(0), 8), x, x, (2,)))
    out, n_calls, rows = g(need, x)
    assert int(n_calls) == 2 and int(rows) == 4  # only chunks of 2: two of them for 3 rows
    np.testing.assert_array_equal(np.asarray(out)[np.asarray(need)], 7.0)


def test_config_errors():
    with pytest.raises(ValueError, match="valid"):
        PlannerConfig(method="mpc")
    with pytest.raises(ValueError, match="horizon"):
        PlannerConfig(horizon=1)
    with pytest.raises(ValueError, match="fractions"):
        chunk_sizes_for(10, (0.0,))
    assert chunk_sizes_for(1000, (1 / 16, 1 / 4, 1.0)) == (63, 250, 1000)


def test_calibrate_by_rollout_reads_off_the_saved_nfe_curve(parts):
    from jaxplan.planners.calibration import calibrate_by_rollout, pick_delta

    env, sample, ecfg, params = parts
    cfg = PlannerConfig(method="ensemble_action", horizon=H, nfe_per_plan=2 * K, chunk_fractions=(1.0,))
    grid = np.array([0.0, 0.02, 0.2, 1e6])
    delta, saved = calibrate_by_rollout(env, make_planner(sample, ecfg, cfg), params, grid, 0.5, episodes_per_delta=2, steps=T)
    assert saved.shape == (4,)
    assert saved[0] == 0.0  # delta 0 replans every step
    np.testing.assert_allclose(saved[-1], 1 - 3 / T, rtol=1e-6)  # a huge delta replans only when the plan runs out
    assert np.all(np.diff(saved) >= 0)
    assert delta == pick_delta(grid, saved, 0.5) and 0.0 <= delta <= 1e6
    with pytest.raises(ValueError, match="non-empty"):
        calibrate_by_rollout(env, make_planner(sample, ecfg, cfg), params, np.array([]), 0.5)


def test_pick_delta_by_return_takes_the_largest_threshold_within_tolerance():
    from jaxplan.planners.calibration import pick_delta_by_return

    d, r = np.array([0.0, 0.1, 0.2, 0.5]), np.array([20.0, 18.0, 10.0, 2.0])
    assert pick_delta_by_return(d, r, 20.0, 5.0) == 0.1
    assert pick_delta_by_return(d, r, 20.0, 0.0) == 0.0
    assert pick_delta_by_return(d, r, 20.0, 100.0) == 0.5
    assert pick_delta_by_return(d, np.array([20.0, 10.0, 17.0, 2.0]), 20.0, 5.0) == 0.2  # not monotone: the largest that passes
    assert pick_delta_by_return(d, r, 100.0, 5.0) == 0.0  # none passes: the smallest
    with pytest.raises(ValueError, match="tolerance"):
        pick_delta_by_return(d, r, 20.0, -1.0)
    with pytest.raises(ValueError, match="same shape"):
        pick_delta_by_return(d, r[:2], 20.0)


def test_pick_most_saved_by_return_saves_most_within_tolerance_across_conditions():
    from jaxplan.planners.calibration import pick_most_saved_by_return

    d = np.array([0.01, 0.05, 0.01, 0.05, 0.05])  # pairs at conditions 0.9, 0.9, 0.7, 0.7, 0.6
    r = np.array([74.0, 40.0, 76.0, 71.0, 60.0])
    s = np.array([0.1, 0.7, 0.1, 0.75, 0.8])
    assert pick_most_saved_by_return(d, r, s, 75.0, 5.0) == 3  # most saved of those at >= 70
    assert pick_most_saved_by_return(d, r, s, 75.0, 1.0) == 2  # 74 and 76 pass, tie on saved: the higher return
    assert pick_most_saved_by_return(d, r, s, 75.0, 100.0) == 4
    assert pick_most_saved_by_return(np.array([0.02, 0.01]), np.array([70.0] * 2), np.array([0.5] * 2), 70.0) == 1  # tie: lower delta
    assert pick_most_saved_by_return(d, r, s, 90.0, 5.0) == -1  # none within: the caller keeps its reference's choice
    with pytest.raises(ValueError, match="tolerance"):
        pick_most_saved_by_return(d, r, s, 75.0, -1.0)
    with pytest.raises(ValueError, match="one shape"):
        pick_most_saved_by_return(d[:2], r, s, 75.0)


def test_select_by_rollout_uses_dd_on_validation_seeds_as_the_reference(parts):
    from jaxplan.planners.calibration import pick_delta_by_return, select_by_rollout

    env, sample, ecfg, params = parts
    cfg = PlannerConfig(method="ensemble_action", horizon=H, nfe_per_plan=2 * K, chunk_fractions=(1.0,))
    policy = make_planner(sample, ecfg, cfg)
    delta, rec = select_by_rollout(env, policy, params, np.array([0.02, 1e6]), lambda r: r, tolerance=0.0,
                                   episodes_per_delta=2, steps=T, seed=3)
    assert rec["grid"] == [0.0, 0.02, 1e6]  # delta 0 (DD) added first as the reference
    assert rec["saved"][0] == 0.0 and rec["reference_return"] == rec["returns"][0]
    np.testing.assert_allclose(rec["saved"][-1], 1 - 3 / T, rtol=1e-6)
    assert delta == pick_delta_by_return(np.array(rec["grid"]), np.array(rec["returns"]), rec["returns"][0], 0.0)
    big, _ = select_by_rollout(env, policy, params, np.array([0.02, 1e6]), lambda r: r, tolerance=np.inf,
                               episodes_per_delta=2, steps=T, seed=3)
    assert big == 1e6
    with pytest.raises(ValueError, match=">= 0"):
        select_by_rollout(env, policy, params, np.array([-1.0]), lambda r: r)


def test_load_models_checks_the_env_it_is_asked_for():
    """The committed hopper models load for hopper; asking for walker2d is a ValueError naming both."""
    import os

    from jaxplan.planners.build import load_models

    root = os.path.join(os.path.dirname(envs.__file__), "..", "assets", "models", "hopper-medium-expert")
    dd, ens = os.path.join(root, "diffuser_dim32.msgpack"), os.path.join(root, "ensemble_nll.msgpack")
    assert load_models(dd, ens, "hopper").diffuser_config.env == "hopper"
    with pytest.raises(ValueError, match="for 'hopper', not 'walker2d'"):
        load_models(dd, ens, "walker2d")


def _unconditional_ops(hlo: str) -> str:
    """The optimised HLO's instructions that run whatever the conditionals decide: ENTRY and what
    it calls (loop bodies included), without descending into a conditional's branches."""
    import re

    comps, name, body = {}, None, []
    for line in hlo.splitlines():
        head = re.match(r"^(ENTRY )?%?([\w.\-]+) .*\{$", line)
        if head and not line.startswith(" "):
            name, body = ("ENTRY" if head.group(1) else head.group(2)), []
        elif line.startswith("}") and name:
            comps[name] = body
            name = None
        elif name:
            body.append(line)
    seen, todo, out = set(), ["ENTRY"], []
    while todo:
        c = todo.pop()
        if c in seen or c not in comps:
            continue
        seen.add(c)
        for line in comps[c]:
            out.append(line)
            if " conditional(" in line:
                continue  # its branches run only when taken
            todo += re.findall(r"(?:body|condition|calls|to_apply)=%?([\w.\-]+)", line)
    return "\n".join(out)


def test_one_episode_runs_the_sampler_only_inside_a_conditional(parts):
    """B = 1: no denoiser op outside a taken branch, so a step without a plan runs no U-Net.

    Session 12 found the compaction loop at B = 1 gathering row 0 whatever the loop index, so
    XLA hoisted the whole sampler out of it and every step paid for a plan (CPU: 0.54 s against
    2 ms for a dim-32 U-Net).
    """
    env, sample, ecfg, params = parts
    policy = make_planner(sample, ecfg, PlannerConfig(horizon=H, nfe_per_plan=2 * K), delta=1e9)
    obs = jnp.zeros((1, 3))
    st = jax.jit(policy.init)(params, obs, jax.random.split(jax.random.PRNGKey(0), 1))
    args = (params, st, obs, jnp.ones((1,), bool), jax.random.split(jax.random.PRNGKey(1), 1))
    hlo = jax.jit(policy.step).lower(*args).compile().as_text()
    assert "convolution(" in hlo  # the U-Net is in the program ...
    always = _unconditional_ops(hlo)
    assert "convolution(" not in always  # ... only behind the replanning decision
    # Without a plan the action is the decision pass's own: one ensemble pass runs unconditionally
    # (session 13: the second, identical pass was half of a planless step on the CPU).
    one_pass = jax.jit(lambda p, o: predict(ecfg, p, o, o)).lower(params.ensemble, obs).compile().as_text()
    assert always.count(" dot(") == one_pass.count(" dot(") > 0
    _, new = jax.jit(policy.step)(*args)
    assert int(new.replans[0]) == 1 and int(new.sampler_calls) == 1  # the first step plans
    _, later = jax.jit(policy.step)(params, new, obs, args[3], args[4])
    assert int(later.replans[0]) == 1 and int(later.sampler_calls) == 1  # the next one does not
