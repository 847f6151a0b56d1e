import re, jax, jax.numpy as jnp
from jaxplan import envs
for label, kw in (("default", {}), ("unrolled LS", dict(unroll_line_search=True)),
                  ("unrolled LS + fixed Newton 8", dict(unroll_line_search=True, fixed_newton_iterations=8))):
    env = envs.make("hopper", **kw)
    s = env.reset(jax.random.PRNGKey(0))
    comp = jax.jit(env.step).lower(s, jnp.zeros(env.action_size)).compile().as_text()
    ws = [l for l in comp.splitlines() if re.search(r"\bwhile\(", l)]
    known = [re.search(r'known_trip_count[^}]*"n":"?(\d+)', l) for l in ws]
    print(label, len(ws), "known trip counts:", [k.group(1) if k else None for k in known], flush=True)
