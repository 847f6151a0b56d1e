"""Environment API: registry, sizes, reset, reset_to, bad actions, scores."""

import concurrent.futures

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxplan.envs as envs


def test_make_unknown_name_lists_valid_names():
    with pytest.raises(ValueError, match=r"hopper.*walker2d"):
        envs.make("cheetah")


@pytest.mark.parametrize("name,obs,act,nq,nv", [("hopper", 11, 3, 6, 6), ("walker2d", 17, 6, 9, 9)])
def test_sizes_and_model_options(name, obs, act, nq, nv):
    env = envs.make(name)
    assert (env.observation_size, env.action_size, env.nq, env.nv) == (obs, act, nq, nv)
    assert envs.OBSERVATION_SIZES[name] == obs and envs.ACTION_SIZES[name] == act
    # The XML's own options are kept: RK4, 2 ms timestep, frame skip 4.
    import mujoco

    assert env.mj_model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert env.dt == pytest.approx(0.008)
    assert "v5" not in env.config.xml_file
    # Solver: the XML's iteration cap, the line search capped at the config's 8 steps.
    assert env.mj_model.opt.iterations == 100 and env.mj_model.opt.ls_iterations == 8
    assert env.sys.opt.ls_iterations == 8


@pytest.mark.parametrize("name", ["hopper", "walker2d"])
def test_step_returns_the_types_reset_returns(name):
    """Same shapes, dtypes and weak types in and out: a jitted step compiles once, not again on its output."""
    env = envs.make(name)
    s0 = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    s1 = jax.eval_shape(env.step, s0, jnp.zeros(env.action_size))
    assert jax.tree.structure(s0) == jax.tree.structure(s1)
    for (path, a), b in zip(jax.tree_util.tree_flatten_with_path(s0)[0], jax.tree.leaves(s1)):
        assert (a.shape, a.dtype, a.weak_type) == (b.shape, b.dtype, b.weak_type), jax.tree_util.keystr(path)


def test_impl_validation(monkeypatch):
    """impl: "jax" by default; "warp" needs naconmax, takes no XLA-only option, and names warp-lang when missing."""
    assert envs.make("hopper").config.impl == "jax" and envs.IMPLS == ("jax", "warp")
    with pytest.raises(ValueError, match=r"impl must be one of \('jax', 'warp'\)"):
        envs.make("hopper", impl="cuda")
    with pytest.raises(ValueError, match="needs naconmax"):
        envs.make("hopper", impl="warp")
    with pytest.raises(ValueError, match="unroll_line_search.*do not apply"):
        envs.make("walker2d", impl="warp", naconmax=16, unroll_line_search=True)
    with pytest.raises(ValueError, match="njmax must be >= 1"):
        envs.make("hopper", impl="warp", naconmax=16, njmax=0)
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "warp" else real(name, *a))
    with pytest.raises(ImportError, match=r"jaxplan\[warp\]"):
        envs.make("hopper", impl="warp", naconmax=16)


def test_solver_caps_override_and_validation():
    env = envs.make("hopper", solver_iterations=12, ls_iterations=None)
    assert env.mj_model.opt.iterations == 12 and env.mj_model.opt.ls_iterations == 50
    with pytest.raises(ValueError, match="ls_iterations must be >= 1"):
        envs.make("hopper", ls_iterations=0)


def test_reset_noise_and_reset_to(env_fns):
    fns = env_fns("hopper")
    env = fns.env
    states = [fns.reset(jax.random.PRNGKey(i)) for i in range(4)]
    qpos = np.stack([np.asarray(s.pipeline_state.qpos) for s in states])
    dev = qpos - np.asarray(env.mj_model.qpos0)
    assert np.all(np.abs(dev) <= 5e-3 + 1e-7) and np.abs(dev).max() > 1e-4
    assert not np.allclose(qpos[0], qpos[1])
    s = states[0]
    assert int(s.info["step_count"]) == 0 and float(s.done) == 0.0
    qp, qv = np.linspace(0, 0.1, env.nq), np.linspace(-20, 20, env.nv)
    qp[1] = 1.25
    s2 = fns.reset_to(qp, qv)
    np.testing.assert_allclose(np.asarray(s2.pipeline_state.qpos), qp, atol=1e-7)
    np.testing.assert_allclose(np.asarray(s2.obs), np.concatenate([qp[1:], np.clip(qv, -10, 10)]), atol=1e-6)
    assert int(s2.info["step_count"]) == 0


def test_reset_to_wrong_shape(env_fns):
    env = env_fns("hopper").env
    with pytest.raises(ValueError, match=r"qpos of shape \(6,\)"):
        env.reset_to(np.zeros(5), np.zeros(6))


def test_wrong_action_shape_names_expected_shape(env_fns):
    fns = env_fns("hopper")
    s = fns.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"\(3,\)"):
        fns.step(s, jnp.zeros(6))


def test_nan_action_terminates_without_corrupting_state(env_fns):
    fns = env_fns("hopper")
    s = fns.reset(jax.random.PRNGKey(0))
    s1 = fns.step(s, jnp.array([0.1, jnp.nan, 0.0]))
    assert float(s1.done) == 1.0 and float(s1.info["terminated"]) == 1.0
    assert float(s1.metrics["nonfinite_action"]) == 1.0
    assert float(s1.reward) == 0.0
    for leaf in (s1.obs, s1.pipeline_state.qpos, s1.pipeline_state.qvel):
        assert np.all(np.isfinite(np.asarray(leaf)))
    np.testing.assert_array_equal(np.asarray(s1.pipeline_state.qpos), np.asarray(s.pipeline_state.qpos))


def test_step_counter_and_reward_terms(env_fns):
    fns = env_fns("hopper")
    s = fns.reset(jax.random.PRNGKey(3))
    a = jnp.array([0.5, -0.5, 0.25])
    s1 = fns.step(s, a)
    assert int(s1.info["step_count"]) == 1
    x0, x1 = float(s.pipeline_state.qpos[0]), float(s1.pipeline_state.qpos[0])
    expected = (x1 - x0) / 0.008 + 1.0 - 1e-3 * float(jnp.sum(a**2))
    assert float(s1.reward) == pytest.approx(expected, abs=1e-4)


def test_normalized_score():
    np.testing.assert_allclose(envs.normalized_score("hopper", [-20.272305, 3234.3]), [0.0, 100.0])
    np.testing.assert_allclose(envs.normalized_score("walker2d", 1.629008 + 0.5 * (4592.3 - 1.629008)), 50.0)
    with pytest.raises(ValueError, match="hopper"):
        envs.normalized_score("ant", 1.0)


def test_unrolled_line_search_fixed_newton_and_rk4_unroll_give_the_same_states_and_restore_mjx():
    """unroll_line_search=True (with MJX's own RK4 unroll of 3) and fixed_newton_iterations=6: MJX's trajectory; the patches are scoped."""
    from mujoco.mjx._src import forward, solver

    from jaxplan.envs.compact_rk4 import MJX_RK4_UNROLL, resolve_rk4_unroll

    original_scan, original_jax, original_forward_jax = solver._while_loop_scan, solver.jax, forward.jax
    actions = jax.random.uniform(jax.random.PRNGKey(1), (15, 3), minval=-1, maxval=1)

    key = jax.random.PRNGKey(0)

    def lowered(env):
        def body(s, a):
            s = env.step(s, a)
            return s, s.obs

        return jax.jit(lambda k: jax.lax.scan(body, env.reset(k), actions)[1]).lower(key)

    # 4 line-search steps (what these models need at most) keep the unrolled program small to compile.
    base_env = envs.make("hopper", ls_iterations=4)
    assert base_env.rk4_unroll == 1  # the default: RK4's stages as a rolled loop
    unrolled_env = envs.make("hopper", unroll_line_search=True, ls_iterations=4, rk4_unroll=MJX_RK4_UNROLL)
    fixed_env = envs.make("hopper", fixed_newton_iterations=6, ls_iterations=4)
    programs = [lowered(base_env), lowered(unrolled_env), lowered(fixed_env)]  # patches act while tracing
    assert solver._while_loop_scan is original_scan and solver.jax is original_jax and forward.jax is original_forward_jax
    with concurrent.futures.ThreadPoolExecutor(2) as pool:  # XLA compiles on the two cores
        base, unrolled, fixed = [c(key) for c in pool.map(lambda p: p.compile(), programs)]
    assert np.isfinite(np.asarray(base)).all()
    # MJX's RK4 unroll of 3 against the rolled loop: the same arithmetic, fused differently
    # by XLA (float32 rounding: ~1e-7 a step, growing slowly over 15 steps).
    np.testing.assert_allclose(np.asarray(unrolled), np.asarray(base), atol=2e-5, rtol=0)
    np.testing.assert_array_equal(np.asarray(fixed), np.asarray(base))
    with pytest.raises(ValueError, match="fixed_newton_iterations"):
        envs.make("hopper", fixed_newton_iterations=0)
    with pytest.raises(ValueError, match="rk4_unroll"):
        envs.make("hopper", rk4_unroll=0)
    assert resolve_rk4_unroll(None) == 1 and resolve_rk4_unroll(2) == 2 and resolve_rk4_unroll(MJX_RK4_UNROLL) == 3


def test_solver_patches_name_the_missing_mjx_internal(monkeypatch):
    """A mujoco-mjx without the patched internals gives a RuntimeError naming it, not an AttributeError."""
    from mujoco.mjx._src import solver

    from jaxplan.envs.unrolled_solver import fixed_newton_iterations, unrolled_line_search

    monkeypatch.delattr(solver, "_while_loop_scan")
    with pytest.raises(RuntimeError, match="_while_loop_scan"):
        with unrolled_line_search():
            pass
    with unrolled_line_search(enabled=False):  # off: nothing is patched, nothing is required
        pass
    monkeypatch.delattr(solver, "jax")
    with pytest.raises(RuntimeError, match="'jax'"):
        with fixed_newton_iterations(4):
            pass
