"""Run the plan sampler only for the episodes that need a plan: gather, sample, scatter.

Inside `vmap`, a per-episode `lax.cond` becomes a select that runs the sampler for every
episode at every step. Here the batch's needing episodes are compacted to the front
(`jnp.nonzero` with a static size), and a `lax.while_loop` runs the sampler on fixed-size
sub-batches ("chunks") until all of them have a plan, so a step where no episode needs a
plan runs no denoiser at all, and one where 5% need one runs a sub-batch of about that size.
Chunk sizes are static (one compiled sampler each); each loop iteration takes the smallest
chunk that covers what remains, or the largest.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp


def chunk_sizes_for(batch: int, fractions: Sequence[float]) -> tuple[int, ...]:
    """Static chunk sizes for a batch: ceil(f * B) for each fraction f, deduplicated, ascending."""
    if not fractions or any(not (0 < f <= 1) for f in fractions):
        raise ValueError(f"chunk fractions must be in (0, 1], got {tuple(fractions)}")
    return tuple(sorted({max(1, math.ceil(f * batch)) for f in fractions}))


def sample_where_needed(
    sample_fn: Callable[[jax.Array, Any], jax.Array],
    need: jax.Array,
    keys: jax.Array,
    inputs: Any,
    current: jax.Array,
    chunk_sizes: Sequence[int],
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Replace `current[i]` by `sample_fn(keys[idx], inputs[idx])` rows for every i with need[i].

    Args:
      sample_fn: `(keys [C], inputs [C, ...]) -> outputs [C, ...]` for a sub-batch of C rows,
        each row depending on its own key only.
      need: [B] bool, which rows to (re)sample.
      keys: [B] per-row PRNG keys.
      inputs: [B, ...] sampler inputs (e.g. normalised observations), or a pytree of such arrays
        (e.g. observations and per-row return conditions), gathered row by row alike.
      current: [B, ...] the present outputs, kept where need is False.
      chunk_sizes: ascending static sub-batch sizes.
    Returns:
      (outputs [B, ...], sampler_calls (int32 scalar), rows_sampled (int32 scalar, padding included)).
    """
    b = need.shape[0]
    sizes = tuple(sorted(set(int(c) for c in chunk_sizes)))
    if sizes[0] < 1:
        raise ValueError(f"chunk sizes must be >= 1, got {sizes}")
    if b == 1:
        # One episode: a plain lax.cond. In the loop below every gathered row would be row 0, so
        # the sampler's inputs would not depend on the loop and XLA's loop-invariant code motion
        # hoists the whole sampler out of it: it then ran at every step, plan needed or not
        # (measured on the CPU in session 12: a step without a plan cost as much as one with).
        one, zero = jnp.ones((), jnp.int32), jnp.zeros((), jnp.int32)

        def sample_one(cur):
            return sample_fn(keys, inputs).astype(cur.dtype), one, one

        def keep(cur):
            return cur, zero, zero

        return jax.lax.cond(need[0], sample_one, keep, current)
    n = jnp.sum(need.astype(jnp.int32))
    # Indices of needing rows first (in order), then the fill value b; padded so any chunk
    # starting before n can be sliced without running off the end.
    order = jnp.nonzero(need, size=b, fill_value=b)[0].astype(jnp.int32)
    order = jnp.concatenate([order, jnp.full((sizes[-1],), b, jnp.int32)])
    size_arr = jnp.asarray(sizes, jnp.int32)

    def run_chunk(c: int):
        def branch(out, start):
            idx = jax.lax.dynamic_slice(order, (start,), (c,))
            valid = idx < b
            safe = jnp.where(valid, idx, 0)
            sub = sample_fn(keys[safe], jax.tree.map(lambda x: x[safe], inputs))
            # Rows past n (padding) are dropped by the out-of-range index b.
            return out.at[jnp.where(valid, idx, b)].set(sub.astype(out.dtype), mode="drop")

        return branch

    branches = [run_chunk(c) for c in sizes]

    def body(carry):
        out, done, calls, rows = carry
        remaining = n - done
        # The smallest chunk that covers what remains, else the largest.
        which = jnp.minimum(jnp.sum((size_arr < remaining).astype(jnp.int32)), len(sizes) - 1)
        if len(branches) == 1:
            out = branches[0](out, done)
        else:
            out = jax.lax.switch(which, branches, out, done)
        c = size_arr[which]
        return out, done + c, calls + 1, rows + c

    zero = jnp.zeros((), jnp.int32)
    out, _, calls, rows = jax.lax.while_loop(lambda c: c[1] < n, body, (current, zero, zero, zero))
    return out, calls, rows
