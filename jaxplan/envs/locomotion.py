"""D4RL-faithful MuJoCo locomotion on MJX: the shared machinery of Hopper and Walker2d.

The dynamics are those of Gymnasium's `hopper.xml` / `walker2d.xml` (the v2-v4 files D4RL's
data came from), loaded from the installed gymnasium package and kept with their own options
(RK4 integrator, timestep 0.002, frame skip 4). Observation, reward, termination, reset noise
and the time limit follow the v3/v4 environments (METHOD.md §4).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx
from jaxplan.envs.compact_rk4 import resolve_rk4_unroll, rk4_unroll
from jaxplan.envs.unrolled_solver import fixed_newton_iterations, unrolled_line_search


def gymnasium_asset(filename: str) -> str:
    """Path of a MuJoCo model file shipped in the installed gymnasium package."""
    spec = importlib.util.find_spec("gymnasium")
    if spec is None or spec.origin is None:
        raise ImportError("gymnasium is required for its MuJoCo model files: pip install 'gymnasium[mujoco]'")
    path = os.path.join(os.path.dirname(spec.origin), "envs", "mujoco", "assets", filename)
    if not os.path.exists(path):
        raise FileNotFoundError(f"gymnasium's model file {filename!r} not found at {path}")
    return path


@dataclasses.dataclass(frozen=True)
class LocomotionConfig:
    """Settings of a D4RL locomotion task; the defaults are Gymnasium v4's."""

    xml_file: str
    frame_skip: int = 4
    forward_reward_weight: float = 1.0
    ctrl_cost_weight: float = 1e-3
    healthy_reward: float = 1.0
    healthy_z_range: tuple[float, float] = (0.7, float("inf"))
    healthy_angle_range: tuple[float, float] = (-0.2, 0.2)
    # Bounds on state_vector()[2:] (qpos[2:], qvel); None disables the check (Walker2d).
    healthy_state_range: tuple[float, float] | None = (-100.0, 100.0)
    reset_noise_scale: float = 5e-3
    # As Gymnasium's option: False keeps unhealthy episodes running (only non-finite ends them).
    terminate_when_unhealthy: bool = True
    velocity_clip: float = 10.0
    # Time limit in env steps; None leaves it to a wrapper (e.g. brax's EpisodeWrapper).
    episode_length: int | None = 1000
    # Constraint-solver caps; None keeps the XML's (100 iterations, 50 line-search steps).
    # MJX runs every line search as a fixed-length scan of `ls_iterations` steps (no early
    # exit), which dominates a GPU step's latency. On these models MJX's float32 line search
    # never needs more than 4 steps: with 8, hopper trajectories are bit-identical to 50
    # and walker2d ones agree to 2e-4 after 100 steps (docs/benchmarks.md).
    solver_iterations: int | None = None
    ls_iterations: int | None = 8
    # Trace line searches unrolled and branch-free (`unrolled_solver.py`): same values, no
    # device-host round trip per line-search step on a GPU; costs compile time.
    unroll_line_search: bool = False
    # Run the solver's Newton loop as exactly this many iterations, each solve frozen once
    # converged (`unrolled_solver.py`): the values of solver_iterations = n with no host
    # read-back of the stopping test per iteration on a GPU. None keeps MJX's while_loop.
    fixed_newton_iterations: int | None = None
    # Unroll of MJX's RK4 stage loop (`compact_rk4.py`): 3 is MJX's own (four `forward`
    # copies per physics step), 1 compiles 26-35% faster on the CPU and 32-38% on an H100 with
    # the same arithmetic (agreeing to float32 rounding) and the same H100 steps/s. None: 1.
    rk4_unroll: int | None = None
    # The physics code behind MJX's API: "jax" (MJX's own XLA code; any JAX device) or "warp"
    # (MuJoCo Warp's kernels, `mjx.put_model(impl="warp")`: MuJoCo's algorithms with their early
    # exits, on a CUDA GPU or, slowly, the CPU; needs the optional warp-lang package,
    # `pip install "jaxplan[warp]"`). The solver options above that patch MJX's XLA code
    # (unroll_line_search, fixed_newton_iterations, rk4_unroll) do not apply to "warp".
    impl: str = "jax"
    # impl="warp" sizes its arrays ahead. naconmax: contacts across all the episodes of a vmapped
    # batch (Warp's contact pool is shared, as MJX's make_data documents), required with "warp";
    # njmax: constraint rows per episode. The planar walker's seven capsules against the floor
    # make at most 14 contacts (4 rows each, pyramidal cone), so 16 x batch size and 128 suffice.
    naconmax: int | None = None
    njmax: int = 128


IMPLS = ("jax", "warp")


def _check_impl(name: str, config: LocomotionConfig) -> None:
    """Reject an unknown `impl`, or "warp" without warp-lang or with options it cannot honour."""
    if config.impl not in IMPLS:
        raise ValueError(f"{name}: impl must be one of {IMPLS}, got {config.impl!r}")
    if config.impl != "warp":
        return
    jax_only = [f for f in ("fixed_newton_iterations", "rk4_unroll") if getattr(config, f) is not None]
    jax_only += ["unroll_line_search"] if config.unroll_line_search else []
    if jax_only:
        raise ValueError(f"{name}: {', '.join(jax_only)} patch MJX's XLA code and do not apply to impl='warp'")
    if config.naconmax is None:
        raise ValueError(f"{name}: impl='warp' needs naconmax, the contacts of a whole batch (e.g. 16 x batch size)")
    for field in ("naconmax", "njmax"):
        if int(getattr(config, field)) < 1:
            raise ValueError(f"{name}: {field} must be >= 1, got {getattr(config, field)}")
    if importlib.util.find_spec("warp") is None:
        raise ImportError(f"{name}: impl='warp' needs the warp-lang package: pip install 'jaxplan[warp]'")


class LocomotionEnv(Env):
    """A planar MuJoCo locomotion task on MJX with brax's functional `Env` interface.

    `State.info` holds `step_count` (env steps since reset), `terminated` (the task's
    termination: unhealthy or non-finite) and `truncated` (the time limit), apart; `done`
    is their union. `State.metrics` holds `x_position` and `x_velocity`.

    A non-finite action (NaN/inf) ends the episode: the physics state is left as it was,
    the reward is 0 and `terminated` is set with `metrics['nonfinite_action'] = 1`.
    """

    def __init__(self, name: str, config: LocomotionConfig):
        self.name = name
        self.config = config
        _check_impl(name, config)
        self.mj_model = mujoco.MjModel.from_xml_path(gymnasium_asset(config.xml_file))
        for field in ("solver_iterations", "ls_iterations", "fixed_newton_iterations"):
            value = getattr(config, field)
            if value is not None and int(value) < 1:
                raise ValueError(f"{name}: {field} must be >= 1, got {value}")
        for opt_field, value in (("iterations", config.solver_iterations), ("ls_iterations", config.ls_iterations)):
            if value is not None:
                setattr(self.mj_model.opt, opt_field, int(value))
        # This process's first device: MJX's default, jax.devices()[0], belongs to process 0
        # when jax.distributed runs several (the same device on one host).
        self._device = jax.local_devices()[0]
        self._rk4_unroll = resolve_rk4_unroll(config.rk4_unroll)
        self.sys = mjx.put_model(self.mj_model, device=self._device, impl=config.impl)
        self._init_qpos = jnp.asarray(self.mj_model.qpos0, dtype=jnp.float32)
        self._init_qvel = jnp.zeros(self.mj_model.nv, dtype=jnp.float32)
        self._dt = float(self.mj_model.opt.timestep) * config.frame_skip

    # --- brax Env interface -------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return (self.mj_model.nq - 1) + self.mj_model.nv

    @property
    def action_size(self) -> int:
        return self.mj_model.nu

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def rk4_unroll(self) -> int:
        """The unroll of MJX's RK4 stage loop this env traces with (`config.rk4_unroll` resolved)."""
        return self._rk4_unroll

    @property
    def dt(self) -> float:
        """Seconds of simulated time per env step (timestep x frame skip)."""
        return self._dt

    @property
    def nq(self) -> int:
        return self.mj_model.nq

    @property
    def nv(self) -> int:
        return self.mj_model.nv

    def reset(self, rng: jax.Array) -> State:
        """Start an episode at the model's rest pose plus uniform noise on qpos and qvel."""
        k1, k2 = jax.random.split(rng)
        s = self.config.reset_noise_scale
        qpos = self._init_qpos + jax.random.uniform(k1, (self.nq,), minval=-s, maxval=s)
        qvel = self._init_qvel + jax.random.uniform(k2, (self.nv,), minval=-s, maxval=s)
        return self.reset_to(qpos, qvel)

    def reset_to(self, qpos: jax.Array, qvel: jax.Array) -> State:
        """Start an episode exactly at the MuJoCo state (qpos, qvel)."""
        qpos = jnp.asarray(qpos, dtype=jnp.float32)
        qvel = jnp.asarray(qvel, dtype=jnp.float32)
        if qpos.shape != (self.nq,) or qvel.shape != (self.nv,):
            raise ValueError(
                f"{self.name}: reset_to expects qpos of shape ({self.nq},) and qvel of shape "
                f"({self.nv},), got {qpos.shape} and {qvel.shape}"
            )
        data = self._make_data().replace(qpos=qpos, qvel=qvel)
        data = mjx.forward(self.sys, data)
        zero = jnp.zeros((), jnp.float32)
        info = {
            "step_count": jnp.zeros((), jnp.int32),
            "terminated": zero,
            "truncated": zero,
        }
        metrics = {"x_position": qpos[0], "x_velocity": zero, "nonfinite_action": zero}
        return State(data, self._obs(data), zero, zero, metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        """Advance one env step (frame_skip physics steps) with the given action."""
        action = jnp.asarray(action)
        if action.shape != (self.action_size,):
            raise ValueError(
                f"{self.name}: action must have shape ({self.action_size},), got {action.shape}"
            )
        action = action.astype(jnp.float32)
        finite_action = jnp.all(jnp.isfinite(action))
        safe_action = jnp.where(finite_action, action, 0.0)
        data0 = state.pipeline_state
        data = self._physics(data0, safe_action)

        x_before, x_after = data0.qpos[0], data.qpos[0]
        x_velocity = (x_after - x_before) / self._dt
        ctrl_cost = self.config.ctrl_cost_weight * jnp.sum(jnp.square(safe_action))
        reward = (
            self.config.forward_reward_weight * x_velocity + self.config.healthy_reward - ctrl_cost
        )
        finite_state = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        ok = finite_action & finite_state
        # A non-finite step never reaches the state: keep the previous physics state.
        data = data.where(~ok, data0)  # MJX's merge: for impl="warp" it keeps Warp's shared contact pool
        reward = jnp.where(ok, reward, 0.0)
        x_velocity = jnp.where(ok, x_velocity, 0.0)

        healthy = self._is_healthy(data) if self.config.terminate_when_unhealthy else True
        # Flags as strong float32 (not weak-typed Python-float results): the state step returns then has
        # the types reset returns, so a jitted step compiles once, not again on its own output.
        one, zero = jnp.ones((), jnp.float32), jnp.zeros((), jnp.float32)
        terminated = jnp.where(ok & healthy, zero, one)
        step_count = state.info["step_count"] + 1
        if self.config.episode_length is None:
            truncated = zero
        else:
            truncated = jnp.where(
                (step_count >= self.config.episode_length) & (terminated == 0), one, zero
            )
        info = dict(state.info, step_count=step_count, terminated=terminated, truncated=truncated)
        metrics = dict(
            state.metrics,
            x_position=data.qpos[0],
            x_velocity=x_velocity,
            nonfinite_action=jnp.where(finite_action, zero, one),
        )
        done = jnp.maximum(terminated, truncated)
        return state.replace(
            pipeline_state=data,
            obs=self._obs(data),
            reward=reward.astype(jnp.float32),
            done=done,
            metrics=metrics,
            info=info,
        )

    # --- helpers --------------------------------------------------------------------------
    def _make_data(self) -> mjx.Data:
        if self.config.impl == "warp":
            return mjx.make_data(self.mj_model, device=self._device, impl="warp",
                                 naconmax=int(self.config.naconmax), njmax=int(self.config.njmax))
        return mjx.make_data(self.sys, device=self._device)

    def _physics(self, data: mjx.Data, action: jax.Array) -> mjx.Data:
        data = data.replace(ctrl=action)
        run = lambda: jax.lax.fori_loop(0, self.config.frame_skip, lambda _, d: mjx.step(self.sys, d), data)
        if self.config.impl == "warp":  # the patches below rewrite MJX's XLA code only
            return run()
        with (unrolled_line_search(self.config.unroll_line_search), fixed_newton_iterations(self.config.fixed_newton_iterations),
              rk4_unroll(self._rk4_unroll)):
            return run()

    def _obs(self, data: mjx.Data) -> jax.Array:
        c = self.config.velocity_clip
        return jnp.concatenate([data.qpos[1:], jnp.clip(data.qvel, -c, c)]).astype(jnp.float32)

    def _is_healthy(self, data: mjx.Data) -> jax.Array:
        cfg = self.config
        z, angle = data.qpos[1], data.qpos[2]
        healthy = (cfg.healthy_z_range[0] < z) & (z < cfg.healthy_z_range[1])
        healthy &= (cfg.healthy_angle_range[0] < angle) & (angle < cfg.healthy_angle_range[1])
        if cfg.healthy_state_range is not None:
            lo, hi = cfg.healthy_state_range
            sv = jnp.concatenate([data.qpos[2:], data.qvel])
            healthy &= jnp.all((lo < sv) & (sv < hi))
        return healthy

    def obs_from_state(self, qpos: jax.Array, qvel: jax.Array) -> jax.Array:
        """The observation D4RL records for a MuJoCo state: qpos[1:], clipped qvel."""
        c = self.config.velocity_clip
        return jnp.concatenate([qpos[1:], jnp.clip(qvel, -c, c)]).astype(jnp.float32)


PolicyFn = Callable[..., jax.Array]
