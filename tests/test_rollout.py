"""Batched rollouts: masking after termination, time limit, agreement with a step-by-step loop, sharding."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxplan.envs as envs

T = 70
LIMIT = 50


def _mixed_policy(action_size):
    """Episodes with params['wild'] set act at random (and fall); the others hold still with PD."""

    def init(params, obs, rng):
        return jnp.zeros(obs.shape[0], jnp.int32)

    def step(params, count, obs, active, rng):
        nu = action_size
        pd = jnp.clip(-obs[:, 2 : 2 + nu] - 0.1 * obs[:, -nu:] - obs[:, 1:2], -1, 1)
        wild = jax.vmap(lambda k: jax.random.uniform(k, (nu,), minval=-1, maxval=1))(rng)
        act = jnp.where(params["wild"][:, None], wild, pd)
        return act, count + active.astype(jnp.int32)

    return envs.Policy(init, step)


@pytest.fixture(scope="module")
def hopper_run():
    env = envs.make("hopper", episode_length=LIMIT)
    run = envs.make_rollout(env, _mixed_policy(env.action_size), T, keep_trajectory=True)
    params = {"wild": jnp.array([True, False, True, False])}
    return env, run(jax.random.PRNGKey(0), 4, params)


def test_masking_after_termination(hopper_run):
    env, res = hopper_run
    traj = jax.tree.map(np.asarray, res.trajectory)
    active = traj["active"]
    assert active.shape == (T, 4)
    np.testing.assert_array_equal(res.lengths, active.sum(0))
    np.testing.assert_allclose(res.returns, traj["rewards"].sum(0), rtol=1e-6)
    assert np.all(traj["rewards"][~active] == 0)
    # Once inactive, an episode never becomes active again, and its observation is frozen.
    for b in range(4):
        L = int(res.lengths[b])
        assert active[:L, b].all() and not active[L:, b].any()
        if L < T - 1:
            np.testing.assert_array_equal(traj["observations"][L + 1 :, b], np.broadcast_to(traj["observations"][L, b], traj["observations"][L + 1 :, b].shape))
    # The policy state saw `active` too: it counted exactly the live steps.
    np.testing.assert_array_equal(res.policy_state, res.lengths)


def test_termination_and_time_limit_kept_apart(hopper_run):
    env, res = hopper_run
    lengths, term, trunc = map(np.asarray, (res.lengths, res.terminated, res.truncated))
    # Random-action hoppers fall before the limit; PD ones stand until the time limit.
    assert np.all(lengths[[0, 2]] < LIMIT) and np.all(term[[0, 2]] == 1) and np.all(trunc[[0, 2]] == 0)
    assert np.all(lengths[[1, 3]] == LIMIT) and np.all(term[[1, 3]] == 0) and np.all(trunc[[1, 3]] == 1)


def test_rollout_matches_step_loop(hopper_run, env_fns):
    env, res = hopper_run
    traj = jax.tree.map(np.asarray, res.trajectory)
    # The session's compiled hopper step (1000-step limit): same dynamics within these 50 steps.
    step = env_fns("hopper").step
    b = 1
    # make_rollout resets episode b with key b of split(first half of split(rng)).
    s = env_fns("hopper").reset(jax.random.split(jax.random.split(jax.random.PRNGKey(0))[0], 4)[b])
    total = 0.0
    for t in range(int(res.lengths[b])):
        # float32 rounding only: XLA fuses the rolled RK4 loop differently batched and alone (1e-6 seen)
        np.testing.assert_allclose(np.asarray(s.obs), traj["observations"][t, b], atol=1e-5)
        s = step(s, jnp.asarray(traj["actions"][t, b]))
        total += float(s.reward)
    assert total == pytest.approx(float(res.returns[b]), rel=1e-5)


def test_bad_arguments():
    env = envs.make("hopper")
    pol = envs.per_episode_policy(lambda p, o, k: jnp.zeros(3))
    with pytest.raises(ValueError, match="num_steps"):
        envs.make_rollout(env, pol, 0)
    run = envs.make_rollout(env, pol, 2)
    with pytest.raises(ValueError, match="batch_size"):
        run(jax.random.PRNGKey(0), 0)
    # An impl="warp" env's contact pool is shared by the batch: tiling episodes (repeats) is refused before any tracing.
    import dataclasses

    from toy_env import PointMass

    toy = PointMass(episode_length=5)
    toy.config = dataclasses.replace(env.config, impl="warp")
    warp_run = envs.make_rollout(toy, envs.per_episode_policy(lambda p, o, k: jnp.zeros(2)), 2)
    with pytest.raises(ValueError, match="impl='warp'.*repeats"):
        warp_run(jax.random.PRNGKey(0), 4, repeats=2)


def _shard_run(devices) -> dict:
    """The rollout both sides of the sharding test run: 6 toy episodes, 30 random steps, a 17-step limit.

    (tests/test_distributed.py shards the planners over 8 devices; the hopper's MJX step is
    vmapped like any other env step, and compiling it twice cost this test over 2 minutes.)
    """
    from toy_env import PointMass

    env = PointMass(episode_length=17)
    pol = envs.per_episode_policy(lambda p, o, k: jax.random.uniform(k, (2,), minval=-1, maxval=1) * p)
    one_call = envs.make_rollout(env, pol, 30, keep_trajectory=True, devices=devices)
    pieces = envs.make_rollout(env, pol, 30, devices=devices, chunk_steps=8)
    for run in (one_call, pieces):  # ahead of time: the runs below compile none of the rollout's programs
        run.compile(jax.random.PRNGKey(0), 6, jnp.float32(0.7))
    out = []
    compiled = _compiled_programs(lambda: out.extend(run(jax.random.PRNGKey(7), 6, jnp.float32(0.7)) for run in (one_call, pieces)))
    res, chunked = out
    plain = envs.make_rollout(env, pol, 30, devices=devices, chunk_steps=8)  # no compile ahead: the run compiles
    plain_compiled = _compiled_programs(lambda: plain(jax.random.PRNGKey(7), 6, jnp.float32(0.7)))
    return {"compiled_in_run": compiled, "plain_pieces_compiled": plain_compiled, "returns": np.asarray(res.returns).tolist(), "lengths": np.asarray(res.lengths).tolist(),
            "chunked_returns": np.asarray(chunked.returns).tolist(), "chunked_lengths": np.asarray(chunked.lengths).tolist(),
            "obs": np.asarray(res.trajectory["observations"]).tolist(),
            "shards": len(res.returns.sharding.device_set) if hasattr(res.returns, "sharding") else 1}


SHARD_SCRIPT = textwrap.dedent(
    """
    import json, sys, jax
    sys.path.insert(0, sys.argv[1])
    from test_rollout import _shard_run
    assert len(jax.devices()) == 4, jax.devices()
    print("RESULT" + json.dumps(_shard_run(jax.devices())))
    """
)


def test_sharded_rollout_equals_one_device():
    """4 fake CPU devices (a subprocess: XLA_FLAGS must precede jax) against one, computed here meanwhile."""
    env = dict(os.environ, XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    here = os.path.dirname(os.path.abspath(__file__))
    proc = subprocess.Popen([sys.executable, "-c", SHARD_SCRIPT, here], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        one = _shard_run(jax.devices()[:1])  # the other core compiles the 4-device program
    finally:
        stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr[-3000:]
    line = [l for l in stdout.splitlines() if l.startswith("RESULT")][-1]
    four = json.loads(line[len("RESULT") :])
    assert four["shards"] == 4 and one["shards"] == 1
    np.testing.assert_array_equal(one["lengths"], four["lengths"])
    np.testing.assert_allclose(one["returns"], four["returns"], rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(one["obs"], four["obs"], rtol=1e-5, atol=1e-4)  # same math, separately compiled
    assert len(one["returns"]) == 6  # 6 episodes on 4 devices: padded to 8, padding dropped
    assert one["lengths"] == [17] * 6  # masked after the limit
    assert one["compiled_in_run"] == four["compiled_in_run"] == []  # run.compile covered the sharded pieces too
    for run in (one, four):  # one 8-step piece program, sharded or not (all end at 17: the remainder never runs)
        assert run["plain_pieces_compiled"].count("jit(advance_pinned)") == 1, run["plain_pieces_compiled"]
    for run in (one, four):  # chunk_steps (pieces, stopping early) gives the one-call rollout, sharded too
        np.testing.assert_array_equal(run["chunked_lengths"], run["lengths"])
        np.testing.assert_allclose(run["chunked_returns"], run["returns"], rtol=1e-6)


def test_stepper_pieces_equal_one_call_rollout():
    from toy_env import PointMass

    env = PointMass(episode_length=9)

    def init(params, obs, rng):
        return jnp.zeros(obs.shape[0])

    def step(params, s, obs, active, rng):  # stochastic, stateful: order and keys must match
        a = jax.vmap(lambda k: jax.random.normal(k, (2,)))(rng) - obs[:, :2]
        return a, s + active * a[:, 0]

    pol = envs.Policy(init, step)
    whole = envs.make_rollout(env, pol, 12)(jax.random.PRNGKey(3), 5)
    start, advance = envs.make_stepper(env, pol, 4)
    reset_key, run_key = jax.random.split(jax.random.PRNGKey(3))
    state = jax.vmap(env.reset)(jax.random.split(reset_key, 5))
    carry = jax.jit(start)(None, state, jax.random.split(run_key, 5))
    adv = jax.jit(advance)
    for _ in range(3):
        carry, _ = adv(None, carry)
    pieces = envs.result_of(carry)
    np.testing.assert_allclose(pieces.returns, whole.returns, rtol=1e-6)
    np.testing.assert_array_equal(pieces.lengths, whole.lengths)
    np.testing.assert_array_equal(pieces.lengths, np.full(5, 9))  # the time limit stops them all
    np.testing.assert_allclose(pieces.policy_state, whole.policy_state, rtol=1e-6)


def test_chunked_rollout_equals_one_call_and_stops_when_all_ended():
    """chunk_steps: pieces (with a remainder piece) give the one-call result; progress sums to num_steps;
    without a trajectory the loop stops after the piece in which the last episode ended."""
    from toy_env import PointMass

    env = PointMass(episode_length=9)

    def init(params, obs, rng):
        return jnp.zeros(obs.shape[0])

    def step(params, s, obs, active, rng):
        a = jax.vmap(lambda k: jax.random.normal(k, (2,)))(rng) - obs[:, :2]
        return a, s + active * a[:, 0]

    pol = envs.Policy(init, step)
    whole = envs.make_rollout(env, pol, 30, keep_trajectory=True)(jax.random.PRNGKey(3), 5)
    seen = []
    traj_run = envs.make_rollout(env, pol, 30, keep_trajectory=True, chunk_steps=4)
    with_traj = traj_run(jax.random.PRNGKey(3), 5, progress=seen.append)
    assert seen == [4] * 7 + [2]  # every piece runs when the trajectory is kept: 7 x 4 + the remainder 2
    for k in whole.trajectory:
        np.testing.assert_allclose(with_traj.trajectory[k], whole.trajectory[k], rtol=1e-6)
    seen.clear()
    short = envs.make_rollout(env, pol, 30, chunk_steps=4)(jax.random.PRNGKey(3), 5, progress=seen.append)
    assert seen == [4, 4, 4, 18]  # all ended at step 9, in the third piece; the bar still reaches 30
    for a, b in ((short.returns, whole.returns), (short.policy_state, whole.policy_state)):
        np.testing.assert_allclose(a, b, rtol=1e-6)
    np.testing.assert_array_equal(short.lengths, np.full(5, 9))
    seen.clear()
    envs.make_rollout(env, pol, 30)(jax.random.PRNGKey(3), 5, progress=seen.append)
    assert seen == [30]  # without pieces: one report for the whole call
    with pytest.raises(ValueError, match="chunk_steps"):
        envs.make_rollout(env, pol, 30, chunk_steps=0)


# make_rollout's jitted programs, by the names jax logs (a run also compiles single eager ops: padding, cuts)
ROLLOUT_PROGRAMS = {"jit(reset)", "jit(run)", "jit(start_pinned)", "jit(advance_pinned)", "jit(<lambda>)"}


def _compiled_programs(fn) -> list[str]:
    """The names of make_rollout's jitted programs (not eager single ops) XLA compiles while `fn()` runs."""
    import logging
    import re

    names = []

    class Grab(logging.Handler):
        def emit(self, record):
            m = re.match(r"Finished XLA compilation of (\S+)", record.getMessage())
            if m:
                names.append(m.group(1))

    grab, logger = Grab(), logging.getLogger("jax")
    logger.addHandler(grab)
    try:
        with jax.log_compiles(True):
            fn()
    finally:
        logger.removeHandler(grab)
    return [n for n in names if n in ROLLOUT_PROGRAMS]


def test_compile_ahead_leaves_nothing_for_the_run_to_compile():
    """`run.compile(...)` compiles what `run` with the same arguments executes, one call or in pieces
    (with a remainder piece and a trajectory); the run then compiles no program."""
    from toy_env import PointMass

    env = PointMass(episode_length=9)

    def init(params, obs, rng):
        return jnp.zeros(obs.shape[0])

    def step(params, s, obs, active, rng):
        return -params * obs[:, :2], s + active

    pol = envs.Policy(init, step)
    for kw in ({}, {"chunk_steps": 4, "keep_trajectory": True}):
        run = envs.make_rollout(env, pol, 10, **kw)
        assert _compiled_programs(lambda: run.compile(jax.random.PRNGKey(0), 5, jnp.float32(0.5)))
        res = []
        assert _compiled_programs(lambda: res.append(run(jax.random.PRNGKey(1), 5, jnp.float32(0.5)))) == []
        np.testing.assert_array_equal(res[0].lengths, np.full(5, 9))
    fresh = envs.make_rollout(env, pol, 10)  # a new shape still compiles in the run: compile is no cache for every shape
    fresh.compile(jax.random.PRNGKey(0), 5, jnp.float32(0.5))
    assert _compiled_programs(lambda: fresh(jax.random.PRNGKey(1), 6, jnp.float32(0.5)))


def test_time_rollout_compiles_ahead_then_times_one_run_per_key():
    """`time_rollout`: the compile first, then one timed run per key, none of which compiles; the last
    run's result is the last key's; no key is an error."""
    from toy_env import PointMass

    env = PointMass(episode_length=9)
    pol = envs.Policy(lambda p, o, k: (), lambda p, s, o, a, k: (jax.vmap(lambda kk: jax.random.uniform(kk, (2,)))(k) * p, s))
    run = envs.make_rollout(env, pol, 9)
    keys = [jax.random.PRNGKey(1), jax.random.PRNGKey(2)]
    comp, seconds, res = envs.time_rollout(run, 4, keys, jnp.float32(0.5))
    assert comp > 0 and len(seconds) == 2 and min(seconds) > 0
    again = []
    assert _compiled_programs(lambda: again.append(run(keys[1], 4, jnp.float32(0.5)))) == []  # compiled ahead
    np.testing.assert_array_equal(res.returns, again[0].returns)
    assert not np.array_equal(res.returns, run(keys[0], 4, jnp.float32(0.5)).returns)  # the keys differ
    with pytest.raises(ValueError, match="at least one key"):
        envs.time_rollout(run, 4, [], jnp.float32(0.5))


def test_repeats_run_the_same_episodes_under_each_copy():
    """repeats=R: copy k of episode i starts where episode i does and draws its keys, so only params differ."""
    from toy_env import PointMass

    env = PointMass(episode_length=9)
    draw = jax.vmap(lambda k: jax.random.uniform(k, (2,), minval=-1, maxval=1))
    pol = envs.Policy(lambda p, o, k: (), lambda p, s, o, a, k: (draw(k) * p[:, None], s))  # p: per-episode scale
    run = envs.make_rollout(env, pol, 9, keep_trajectory=True)
    scale = jnp.array([0.5, 0.5, 0.5, 0.5, 0.5, 0.5])
    same = run(jax.random.PRNGKey(1), 6, scale, repeats=3)
    obs = np.asarray(same.trajectory["observations"])  # (T, 6): copies at i, i + 2, i + 4
    np.testing.assert_array_equal(obs[:, 0], obs[:, 2])
    np.testing.assert_array_equal(obs[:, 1], obs[:, 5])
    assert not np.allclose(obs[:, 0], obs[:, 1])  # the two distinct episodes differ
    diff = run(jax.random.PRNGKey(1), 6, scale.at[2:4].set(1.0), repeats=3)
    dobs = np.asarray(diff.trajectory["observations"])
    np.testing.assert_array_equal(dobs[0, 0], dobs[0, 2])  # same start ...
    assert not np.allclose(dobs[1:, 0], dobs[1:, 2])  # ... then the copy with the other param moves otherwise
    np.testing.assert_array_equal(dobs[:, 0], dobs[:, 4])
    with pytest.raises(ValueError, match="repeats"):
        run(jax.random.PRNGKey(1), 6, scale, repeats=4)
    with pytest.raises(ValueError, match="init_state"):
        run(jax.random.PRNGKey(1), 6, scale, init_state=jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 6)), repeats=2)
