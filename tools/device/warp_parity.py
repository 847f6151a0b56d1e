"""jaxplan's env with impl="warp" against MuJoCo C (Gymnasium v4's dynamics) from the same states and actions.

Usage: python tools/device/warp_parity.py ENV B T [OUT.json]. B episodes start from reset noise; each is stepped
with uniform random actions for T env steps and compared, until MuJoCo C's episode terminates, with MuJoCo C
(`mj_step` x frame skip, float64) on the observation (qpos[1:], clipped qvel) and the reward.
"""

import json
import sys
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import jaxplan.envs as envs
from jaxplan.provenance import device_name


def main(name: str, b: int, t: int, out: str | None = None) -> dict:
    """Max-abs observation and reward error of the warp env against MuJoCo C over B episodes."""
    env = envs.make(name, impl="warp", naconmax=16 * b, terminate_when_unhealthy=False)
    rng = np.random.default_rng(0)
    m = env.mj_model
    qpos0 = m.qpos0 + rng.uniform(-5e-3, 5e-3, (b, m.nq))
    qvel0 = rng.uniform(-5e-3, 5e-3, (b, m.nv))
    acts = rng.uniform(-1, 1, (t, b, m.nu)).astype(np.float32)

    @jax.jit
    def roll(qp, qv, acts):
        s = jax.vmap(env.reset_to)(qp, qv)
        return jax.lax.scan(lambda s, a: (lambda n: (n, (n.obs, n.reward)))(jax.vmap(env.step)(s, a)), s, acts)[1]

    t0 = time.perf_counter()
    obs, rew = jax.block_until_ready(roll(jnp.asarray(qpos0, jnp.float32), jnp.asarray(qvel0, jnp.float32), jnp.asarray(acts)))
    seconds = time.perf_counter() - t0
    obs, rew = np.asarray(obs), np.asarray(rew)
    gym_env = {"hopper": "Hopper-v4", "walker2d": "Walker2d-v4"}[name]
    obs_err, rew_err, steps = 0.0, 0.0, []
    cfg = env.config
    for i in range(b):
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = qpos0[i], qvel0[i]
        mujoco.mj_forward(m, d)
        for k in range(t):
            x0 = d.qpos[0]
            d.ctrl[:] = acts[k, i]
            for _ in range(cfg.frame_skip):
                mujoco.mj_step(m, d)
            o = np.concatenate([d.qpos[1:], np.clip(d.qvel, -cfg.velocity_clip, cfg.velocity_clip)])
            r = (d.qpos[0] - x0) / env.dt + cfg.healthy_reward - cfg.ctrl_cost_weight * np.sum(np.square(acts[k, i]))
            obs_err = max(obs_err, float(np.abs(o - obs[k, i]).max()))
            rew_err = max(rew_err, float(abs(r - rew[k, i])))
            z, ang = d.qpos[1], d.qpos[2]
            lo, hi = cfg.healthy_z_range
            alo, ahi = cfg.healthy_angle_range
            if not (lo < z < hi and alo < ang < ahi):
                break
        steps.append(k + 1)
    row = {"env": name, "reference": f"MuJoCo C {mujoco.__version__} ({gym_env}'s dynamics)", "B": b, "T": t,
           "steps_compared_mean": float(np.mean(steps)), "steps_compared_max": int(max(steps)),
           "max_abs_obs_error": obs_err, "max_abs_reward_error": rew_err,
           "seconds_incl_compile": seconds, "device": device_name()}
    print(json.dumps(row), flush=True)
    if out:
        json.dump(row, open(out, "w"), indent=1)
    return row


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], int(a[1]), int(a[2]), a[3] if len(a) > 3 else None)
