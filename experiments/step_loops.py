"""Count the while loops left in one compiled env step, and which have a known trip count.

On a GPU, XLA's while-thunk reads a loop's predicate back to the host after every iteration
unless the trip count is known at compile time; this script shows, on any backend, which of
the env options remove that read-back. Usage: python experiments/step_loops.py [--env hopper]
"""

from __future__ import annotations

import argparse
import json
import re

import jax
import jax.numpy as jnp

from jaxplan import envs

VARIANTS = (
    ("MJX default (while-loop Newton, scanned line search)", {}),
    ("unrolled line search", {"unroll_line_search": True}),
    ("unrolled line search + fixed Newton 8", {"unroll_line_search": True, "fixed_newton_iterations": 8}),
)


def step_loops(env) -> list[int | None]:
    """Known trip count (None: data-dependent) of each while loop in the compiled `env.step`."""
    state = env.reset(jax.random.PRNGKey(0))
    text = jax.jit(env.step).lower(state, jnp.zeros(env.action_size)).compile().as_text()
    loops = [line for line in text.splitlines() if re.search(r"\bwhile\(", line)]
    counts = [re.search(r'known_trip_count[^}]*"n":"?(\d+)', line) for line in loops]
    return [int(c.group(1)) if c else None for c in counts]


def main() -> None:
    """Print one row per variant: loops in the compiled step and their known trip counts."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", nargs="*", default=["hopper", "walker2d"], choices=envs.names())
    ap.add_argument("--out", default=None, help="also write the rows to this JSON file")
    args = ap.parse_args()
    device = jax.devices()[0].device_kind
    print("| env | variant | while loops | data-dependent | known trip counts | device |\n|---|---|---|---|---|---|")
    rows = []
    for name in args.env:
        for label, kw in VARIANTS:
            counts = step_loops(envs.make(name, **kw))
            known = [c for c in counts if c is not None]
            rows.append({"env": name, "variant": label, "options": kw, "trip_counts": counts, "device": device,
                         "backend": jax.default_backend(), "jax": jax.__version__})
            print(f"| {name} | {label} | {len(counts)} | {len(counts) - len(known)} | {known} | {device} |", flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
