"""Batched rollouts: B episodes for T steps in one jitted `lax.scan`, episodes sharded over devices.

A policy is a pair of pure functions over the whole batch (so a planner can decide per batch
which episodes need a new plan):

- ``init(params, obs [B, obs_dim], rng [B]) -> policy_state``
- ``step(params, policy_state, obs [B, obs_dim], active [B] bool, rng [B]) -> (actions [B, A], policy_state)``

``rng`` holds one key per episode, so what an episode draws does not depend on which other
episodes share its batch (or its device). ``active`` is False for episodes that already ended
(and for the padding `make_rollout` adds to fill every device, which never starts).
``params`` are replicated on every device; ``policy_state`` leaves are batch-leading.
"""

from __future__ import annotations

import time
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from mujoco import mjx

from brax.envs.base import Env, State

from jaxplan.distributed import put, spans_processes


class Policy(NamedTuple):
    """A batch policy: `init` builds its per-episode state, `step` acts."""

    init: Callable[..., Any]
    step: Callable[..., tuple[jax.Array, Any]]


class RolloutResult(NamedTuple):
    """Per-episode outcome of a rollout; `trajectory` is time-major when kept."""

    returns: jax.Array  # [B] sum of rewards until the episode ended
    lengths: jax.Array  # [B] env steps until the episode ended
    terminated: jax.Array  # [B] 1 if the episode ended by the task's termination
    truncated: jax.Array  # [B] 1 if it ended by the time limit
    policy_state: Any  # the policy's final state
    trajectory: dict[str, jax.Array] | None  # observations/actions/rewards/active: [T, B, ...]


def per_episode_policy(fn: Callable[[Any, jax.Array, jax.Array], jax.Array]) -> Policy:
    """Make a batch `Policy` from `fn(params, obs [obs_dim], rng) -> action`, vmapped over episodes."""

    def init(params, obs, rng):
        return ()

    def step(params, state, obs, active, rng):
        return jax.vmap(fn, in_axes=(None, 0, 0))(params, obs, rng), state

    return Policy(init, step)


def _tree_where(pred: jax.Array, a, b):
    """Per-episode select between two batch-leading pytrees; MJX's `Data.where` for physics states
    (for impl="warp" it leaves Warp's contact pool, shared by the batch, as `a` has it)."""

    def one(p, x, y):  # one episode
        if isinstance(x, mjx.Data):
            return y.where(p, x)
        return jax.tree.map(lambda u, v: jnp.where(p, u, v), x, y)

    is_data = lambda x: isinstance(x, mjx.Data)
    return jax.tree.map(lambda x, y: jax.vmap(one)(pred, x, y), a, b, is_leaf=is_data)


class RolloutCarry(NamedTuple):
    """A rollout between two pieces: everything `advance` needs to go on."""

    env_state: State  # [B] env states (finished episodes frozen at their last state)
    policy_state: Any  # the policy's state
    keys: jax.Array  # [B] per-episode keys
    active: jax.Array  # [B] bool, False once the episode ended
    returns: jax.Array  # [B] rewards summed so far
    lengths: jax.Array  # [B] env steps taken so far


def make_stepper(env: Env, policy: Policy, num_steps: int, keep_trajectory: bool = False):
    """`(start, advance)`: a rollout run `num_steps` at a time, for timing or watching it go.

    ``start(params, env_state [B], keys [B], active=None) -> RolloutCarry`` initialises the
    policy (``active`` [B] bool: episodes that run, default all; the others never act, as
    `make_rollout`'s padding); ``advance(params, carry) -> (carry, trajectory or None)`` runs
    `num_steps` env steps in one `lax.scan`. Pieces chained this way give exactly the one-call
    rollout of the same total length (`make_rollout` is one `start` plus one `advance`). Both
    are pure; jit them.
    """
    vstep = jax.vmap(env.step)

    def start(params, env_state: State, keys: jax.Array, active: jax.Array | None = None) -> RolloutCarry:
        keys, init_keys = _split_each(keys)
        policy_state = policy.init(params, env_state.obs, init_keys)
        b = env_state.obs.shape[0]
        active = jnp.ones((b,), bool) if active is None else active
        return RolloutCarry(env_state, policy_state, keys, active, jnp.zeros((b,), jnp.float32), jnp.zeros((b,), jnp.int32))

    def body(params, carry: RolloutCarry, _):
        state, pstate, keys, active, ret, length = carry
        keys, step_keys = _split_each(keys)
        actions, pstate = policy.step(params, pstate, state.obs, active, step_keys)
        nstate = vstep(state, actions)
        reward = jnp.where(active, nstate.reward, 0.0)
        out = None
        if keep_trajectory:
            out = {"observations": state.obs, "actions": actions, "rewards": reward, "active": active}
        # A finished episode stays frozen at its last state and collects nothing more.
        nstate = _tree_where(active, nstate, state)
        ret = ret + reward
        length = length + active.astype(jnp.int32)
        active = active & (nstate.done == 0)
        return RolloutCarry(nstate, pstate, keys, active, ret, length), out

    def advance(params, carry: RolloutCarry):
        return jax.lax.scan(lambda c, x: body(params, c, x), carry, None, length=num_steps)

    return start, advance


def result_of(carry: RolloutCarry, trajectory: dict[str, jax.Array] | None = None) -> RolloutResult:
    """The `RolloutResult` of a rollout that has reached `carry`."""
    info = carry.env_state.info
    return RolloutResult(carry.returns, carry.lengths, info["terminated"], info["truncated"], carry.policy_state, trajectory)


def _scan_rollout(env: Env, policy: Policy, num_steps: int, keep_trajectory: bool):
    """The jittable body: (params, env_state [B], keys [B], active [B]) -> RolloutResult."""
    start, advance = make_stepper(env, policy, num_steps, keep_trajectory)

    def run(params, env_state: State, keys: jax.Array, active: jax.Array):
        carry, traj = advance(params, start(params, env_state, keys, active))
        return result_of(carry, traj)

    return run


def _pin(carry: RolloutCarry, shardings: tuple[NamedSharding, NamedSharding] | None) -> RolloutCarry:
    """The carry with its batch-leading leaves sharded over episodes and the others replicated
    (`shardings` = (batch, replicated); None on one device: unchanged)."""
    if shardings is None:
        return carry
    batch, replicated = shardings
    b = carry.active.shape[0]
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, batch if x.ndim >= 1 and x.shape[0] == b else replicated), carry)


def _chunked_rollout(env: Env, policy: Policy, num_steps: int, chunk: int, keep_trajectory: bool, out_sharding,
                     shardings: tuple[NamedSharding, NamedSharding] | None = None):
    """`_scan_rollout` as jitted pieces of `chunk` steps: (params, env_state, keys, active, progress) -> RolloutResult.

    With `shardings` (several devices) every piece takes and gives its carry in one layout (`_pin`):
    otherwise `start`'s fresh zeros come out replicated, a piece's sharded, and the first piece
    compiles once more than the others."""

    def pinned(stepper):
        start, advance = stepper

        def start_pinned(params, env_state, keys, active):
            return _pin(start(params, env_state, keys, active), shardings)

        def advance_pinned(params, carry):
            carry, traj = advance(params, carry)
            return _pin(carry, shardings), traj

        return jax.jit(start_pinned), jax.jit(advance_pinned)

    start, advance = pinned(make_stepper(env, policy, chunk, keep_trajectory))
    rest = num_steps % chunk
    advance_rest = pinned(make_stepper(env, policy, rest, keep_trajectory))[1] if rest else None
    finish = jax.jit(lambda c, t: result_of(c, t), out_shardings=out_sharding)
    any_active = jax.jit(lambda c: jnp.any(c.active), out_shardings=out_sharding)  # readable on every process

    def run(params, env_state: State, keys: jax.Array, active: jax.Array, progress=None):
        carry = start(params, env_state, keys, active)
        pieces, done = [], 0
        while done < num_steps:
            n = chunk if num_steps - done >= chunk else rest
            carry, traj = (advance if n == chunk else advance_rest)(params, carry)
            pieces.append(traj)
            still_running = bool(any_active(carry))  # waits for the piece: progress counts steps run, not dispatched
            done += n
            if progress is not None:
                progress(n)
            # Nothing is left to change once every episode has ended (the trajectory, if kept, runs to the end).
            if not keep_trajectory and not still_running:
                if progress is not None and done < num_steps:
                    progress(num_steps - done)
                break
        traj = jax.tree.map(lambda *xs: jnp.concatenate(xs), *pieces) if keep_trajectory else None
        return finish(carry, traj)

    def compile(params, env_state: State, keys: jax.Array, active: jax.Array) -> None:
        """Compile every piece `run` may call, from the argument shapes alone (on several devices with the
        shardings each compiled piece gives its outputs, so the sharded run finds the programs it calls;
        `_pin` gives start's carry and a piece's one layout, so one program serves every full piece)."""

        def outputs(fn, *args):  # compile fn for args; the avals of what it returns (sharded as on the devices)
            compiled = fn.lower(*args).compile()
            return jax.tree.map(lambda a, sh: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sh if shardings else None),
                                jax.eval_shape(fn, *args), compiled.output_shardings)

        after, traj = outputs(advance, params, outputs(start, params, env_state, keys, active))
        outputs(any_active, after)
        if rest:
            after = outputs(advance_rest, params, after)[0]
        if keep_trajectory:  # the pieces' trajectories, concatenated to the full length
            whole = lambda x: jax.ShapeDtypeStruct((num_steps,) + x.shape[1:], x.dtype, sharding=x.sharding)
            traj = jax.tree.map(whole, traj)
        outputs(finish, after, traj)

    run.compile = compile
    return run


def _split_each(keys: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Split every per-episode key in two."""
    pair = jax.vmap(jax.random.split)(keys)
    return pair[:, 0], pair[:, 1]


def make_rollout(
    env: Env,
    policy: Policy,
    num_steps: int,
    *,
    keep_trajectory: bool = False,
    devices: list | None = None,
    chunk_steps: int | None = None,
):
    """Build `run(rng, batch_size, params=None, init_state=None, repeats=1, progress=None) -> RolloutResult`.

    The B episodes run in one jitted `lax.scan` over `num_steps` env steps (vmapped over
    episodes). After an episode ends it is masked: no more reward, steps or state changes,
    as D4RL's evaluation counts it. With several devices (by default every device, of every
    process after `jaxplan.distributed.initialize`) the episode axis is sharded across them (a
    1-D `Mesh` named "episodes"); B is padded up to a multiple of the device count with copies
    of the last episode that never act (inactive from the start) and are dropped from the
    result, so the per-episode numbers equal the one-device run's. A policy's batch-level
    counters (e.g. the planners' sampler calls) count the padded batch.

    Args:
      env: a brax-style functional environment (e.g. `jaxplan.envs.make("hopper")`).
      policy: a batch `Policy` (see module docstring) or `per_episode_policy(fn)`.
      num_steps: T, env steps to run.
      keep_trajectory: also return time-major observations, actions, rewards, active masks.
      devices: devices to shard episodes over; default `jax.devices()`.
      chunk_steps: run the scan `chunk_steps` env steps per jitted call (`make_stepper`'s pieces,
        the same result as one call) instead of one call of `num_steps`. `run(..., progress=f)`
        then calls `f(n)` once each piece has run (not when it is dispatched) with the env steps
        it advanced (without pieces, `f(num_steps)` once the call has run). Without a trajectory the rollout stops after the piece in which the last
        episode ended (returns, lengths and planner counters are those of the full run; only
        per-episode keys inside `policy_state` stop advancing). A `num_steps` that is no multiple
        of it compiles one more piece for the remainder.

    `run(..., repeats=R)` makes the batch R copies of the same B / R episodes (the same initial
    states and per-episode keys, episode i + k B / R a copy of episode i): common random numbers,
    so per-episode params (e.g. one threshold per copy) are compared on the same episodes.

    `run.compile(rng, batch_size, params=None, init_state=None, repeats=1)` compiles ahead of time
    what `run` with arguments of those shapes executes, without running an episode: a timed run
    then needs no warm-up run.
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    if chunk_steps is not None and chunk_steps < 1:
        raise ValueError(f"chunk_steps must be >= 1 or None, got {chunk_steps}")
    devices = list(devices) if devices is not None else jax.devices()
    mesh = Mesh(np.array(devices), ("episodes",))
    batch_sharding = NamedSharding(mesh, PartitionSpec("episodes"))
    replicated = NamedSharding(mesh, PartitionSpec())
    # Across hosts the result comes back replicated, so every process can read it.
    multi_host = spans_processes(mesh)
    out_sharding = replicated if multi_host else None
    reset = jax.jit(jax.vmap(env.reset))
    if chunk_steps is None:
        one_call = jax.jit(_scan_rollout(env, policy, num_steps, keep_trajectory), out_shardings=out_sharding)

        def body(params, env_state, keys, active, progress=None):
            result = one_call(params, env_state, keys, active)
            if progress is not None:  # one report, once the whole call has run
                jax.block_until_ready(result)
                progress(num_steps)
            return result
    else:
        body = _chunked_rollout(env, policy, num_steps, min(chunk_steps, num_steps), keep_trajectory, out_sharding,
                                (batch_sharding, replicated) if len(devices) > 1 else None)

    def prepare(rng, batch_size, params, init_state, repeats):
        """`run`'s arguments as the jitted program takes them: (params, env_state, keys, active), padded."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if repeats < 1 or batch_size % repeats:
            raise ValueError(f"repeats must be >= 1 and divide batch_size {batch_size}, got {repeats}")
        if repeats > 1 and init_state is not None:
            raise ValueError("repeats > 1 draws its own initial states: leave init_state out")
        n = len(devices)
        padded = -(-batch_size // n) * n
        if getattr(getattr(env, "config", None), "impl", "jax") == "warp" and (repeats > 1 or padded > batch_size):
            # Tiling or padding copies episodes leaf by leaf, which would also copy Warp's contact pool (shared
            # by the batch, sized by naconmax): not supported.
            raise ValueError("impl='warp' envs take neither repeats > 1 nor a batch that the devices do not divide")
        reset_key, run_key = jax.random.split(rng)
        unique = batch_size // repeats
        tile = lambda x: jnp.tile(x, (repeats,) + (1,) * (x.ndim - 1)) if repeats > 1 else x
        keys = tile(jax.random.split(run_key, unique))
        if init_state is None:
            init_state = jax.tree.map(tile, reset(jax.random.split(reset_key, unique)))
        elif init_state.obs.shape[0] != batch_size:
            raise ValueError(f"init_state holds {init_state.obs.shape[0]} episodes, batch_size is {batch_size}")
        pad = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], padded - batch_size, axis=0)]) if padded > batch_size else x
        keys, init_state = jax.tree.map(pad, (keys, init_state))
        active = jnp.arange(padded) < batch_size
        if n > 1:
            keys, init_state, active = put((keys, init_state, active), batch_sharding)
            params = put(params, replicated)
        return params, init_state, keys, active

    def run(rng: jax.Array, batch_size: int, params: Any = None, init_state: State | None = None, repeats: int = 1,
            progress: Callable[[int], None] | None = None) -> RolloutResult:
        args = prepare(rng, batch_size, params, init_state, repeats)
        padded = args[3].shape[0]
        result = body(*args, progress)
        if padded > batch_size:
            # Batch-leading leaves lose their padding; batch-level (e.g. scalar) leaves stay.
            cut = lambda x: x[:batch_size] if getattr(x, "ndim", 0) >= 1 and x.shape[0] == padded else x
            traj = None if result.trajectory is None else jax.tree.map(lambda x: x[:, :batch_size], result.trajectory)
            result = RolloutResult(*(jax.tree.map(cut, f) for f in result[:5]), traj)
        return result

    def compile(rng: jax.Array, batch_size: int, params: Any = None, init_state: State | None = None,
                repeats: int = 1) -> None:
        """Compile what `run` with these arguments executes, without running an episode (ahead of time:
        the run then reuses the compiled programs, so a timed run needs no warm-up run)."""
        args = prepare(rng, batch_size, params, init_state, repeats)
        if chunk_steps is None:
            one_call.lower(*args).compile()
        else:
            body.compile(*args)

    run.compile = compile
    return run


def time_rollout(run: Callable, batch_size: int, keys: Sequence[jax.Array], params: Any = None) -> tuple[float, list[float], RolloutResult]:
    """(compile s, seconds of each run, last result) of a `make_rollout` run compiled ahead of time, then run once per key.

    No warm-up rollout: the first timed run is the program's first execution, and no run's seconds
    include the compile (which needs only the shapes, so any key of the list serves for it)."""
    if not len(keys):
        raise ValueError("time_rollout needs at least one key (one timed run)")
    t0 = time.perf_counter()
    run.compile(keys[0], batch_size, params)
    compile_s = time.perf_counter() - t0
    seconds, res = [], None
    for key in keys:
        t0 = time.perf_counter()
        res = jax.block_until_ready(run(key, batch_size, params))
        seconds.append(time.perf_counter() - t0)
    return compile_s, seconds, res


def rollout(env: Env, policy: Policy, rng: jax.Array, batch_size: int, num_steps: int, params: Any = None, **kw) -> RolloutResult:
    """One-shot convenience around `make_rollout` (compiles every call: prefer `make_rollout`)."""
    return make_rollout(env, policy, num_steps, **kw)(rng, batch_size, params)
