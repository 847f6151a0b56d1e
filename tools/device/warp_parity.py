"""jaxplan's env with impl="warp" against Gymnasium v4's CPU MuJoCo env from the same states and actions.

Usage: python tools/device/warp_parity.py ENV B T [OUT.json]. B episodes start from reset noise; each takes
uniform random actions for up to T env steps and is compared, until Gymnasium's episode terminates, with
`jaxplan.envs.host.make_gym_env(ENV)` (the parity tests' reference) on observation, reward and the step it ends.
"""

import json
import sys
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import jaxplan.envs as envs
from jaxplan.envs.host import GYMNASIUM_IDS, make_gym_env
from jaxplan.provenance import device_name


def main(name: str, b: int, t: int, out: str | None = None) -> dict:
    """Max-abs observation and reward error of the warp env against Gymnasium over B episodes."""
    env = envs.make(name, impl="warp", naconmax=16 * b)
    rng = np.random.default_rng(0)
    m, noise = env.mj_model, env.config.reset_noise_scale
    qpos0 = m.qpos0 + rng.uniform(-noise, noise, (b, m.nq))
    qvel0 = rng.uniform(-noise, noise, (b, m.nv))
    acts = rng.uniform(-1, 1, (t, b, m.nu)).astype(np.float32)

    @jax.jit
    def roll(qp, qv, acts):
        def step(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, (s.obs, s.reward, s.info["terminated"])

        return jax.lax.scan(step, jax.vmap(env.reset_to)(qp, qv), acts)[1]

    t0 = time.perf_counter()
    out_dev = jax.block_until_ready(roll(jnp.asarray(qpos0, jnp.float32), jnp.asarray(qvel0, jnp.float32), jnp.asarray(acts)))
    seconds = time.perf_counter() - t0
    obs, rew, terminated = map(np.asarray, out_dev)
    ref = make_gym_env(name)
    obs_err, rew_err, steps, same_end = 0.0, 0.0, [], 0
    for i in range(b):
        ref.reset(seed=i)
        ref.set_state(qpos0[i], qvel0[i])
        for k in range(t):
            o, r, term, _, _ = ref.step(acts[k, i])
            obs_err = max(obs_err, float(np.abs(o - obs[k, i]).max()))
            rew_err = max(rew_err, float(abs(r - rew[k, i])))
            if term or terminated[k, i]:
                same_end += int(bool(term) == bool(terminated[k, i]))
                break
        steps.append(k + 1)
    row = {"env": name, "reference": f"Gymnasium {GYMNASIUM_IDS[name]} on MuJoCo C {mujoco.__version__}", "B": b, "T": t,
           "steps_compared_mean": float(np.mean(steps)), "steps_compared_max": int(max(steps)),
           "max_abs_obs_error": obs_err, "max_abs_reward_error": rew_err, "terminated_on_the_same_step": same_end,
           "seconds_incl_compile": seconds, "device": device_name()}
    print(json.dumps(row), flush=True)
    if out:
        with open(out, "w") as f:
            json.dump(row, f, indent=1)
    return row


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], int(a[1]), int(a[2]), a[3] if len(a) > 3 else None)
