"""What the experiment scripts share: argument types, so a bad size fails at parse time with one
message, and a progress bar over a chunked rollout."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any, Callable


def _bounded_int(lowest: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < lowest:
            raise argparse.ArgumentTypeError(f"must be >= {lowest}, got {value}")
        return value

    return parse


positive_int = _bounded_int(1)
"""argparse `type=` for sizes and counts: an int >= 1 ("argument --batch: must be >= 1, got 0")."""

non_negative_int = _bounded_int(0)
"""argparse `type=` for counts where 0 means "off": an int >= 0."""


def run_with_bar(run: Callable[..., Any], args: tuple, steps: int, desc: str, progress: bool, log_lines: bool = False) -> Any:
    """`run(*args, progress=bar.update)` under a tqdm bar of `steps` env steps, blocked until done.

    Without the bar, `log_lines` prints one plain line per reported piece instead (for logs: a run
    cut short by a time limit still shows how far it got)."""
    import time

    import jax
    import tqdm

    with tqdm.tqdm(total=steps, unit="step", desc=desc, disable=not progress, file=sys.stdout) as bar:
        if progress or not log_lines:
            return jax.block_until_ready(run(*args, progress=bar.update))
        t0, done = time.perf_counter(), [0]

        def line(n: int) -> None:
            done[0] += n
            print(f"{desc}: {done[0]}/{steps} env steps at {time.perf_counter() - t0:.0f} s", flush=True)

        return jax.block_until_ready(run(*args, progress=line))


def add_denoiser_flags(ap: argparse.ArgumentParser) -> None:
    """--conv-impl and --sample-dtype: how the U-Net computes while planning (same checkpoint)."""
    from jaxplan.nets import CONV_IMPL_NAMES
    from jaxplan.planners.build import SAMPLE_DTYPES

    ap.add_argument("--conv-impl", default="auto", choices=CONV_IMPL_NAMES,
                    help="U-Net convolutions: auto (default: one GEMM each for calls of at most 1000 rows on a GPU, "
                         "XLA's otherwise and always on the CPU; EA at B = 1000 3x faster on the H100 in session 44), "
                         "XLA's (cuDNN on a GPU), or one GEMM each (jaxplan.nets.conv)")
    ap.add_argument("--sample-dtype", default="float32", choices=SAMPLE_DTYPES,
                    help="operand dtype of the U-Net's convolutions and matmuls while sampling")


def add_target_return_flag(ap: argparse.ArgumentParser) -> None:
    """--target-return: the normalized return the diffuser's plans are conditioned on (the paper's 0.9)."""

    def target(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
        return value

    ap.add_argument("--target-return", type=target, default=0.9,
                    help="normalized return the plans are conditioned on (default: the paper's 0.9); a dataset's "
                         "labels are its discounted returns-to-go over returns_scale, so a value above the data's "
                         "largest label asks the diffuser to extrapolate")


def denoiser_options(args: argparse.Namespace) -> dict:
    """The keyword arguments of `planner_from_models` that `add_denoiser_flags` parsed."""
    return {"conv_impl": args.conv_impl, "sample_dtype": args.sample_dtype}
