"""Benchmark: training and plan-sampling speed of the Decision Diffuser and the ensemble, float32 vs bfloat16.

Measures, on the default device:
  - matmul rate (n x n, float32 at the default precision and at "highest", bfloat16);
  - diffusion training steps/s at batch 32 and 256 (one optimiser step on that many windows,
    grad_accum 1; the paper's default is 32 x 2 = 64), paper-size U-Net unless --dim is given;
  - ensemble training steps/s (M = 5, 2 x 512, batch 256, MSE head);
  - plan-sampling latency at B = 1 and B = 100 (K = 100, classifier-free guidance: both passes
    fused into one 2B call per step);
  - the sampling floor: FLOPs per plan (unet_forward_flops x NFE x B) / measured matmul rate;
  - one denoiser call (U-Net forward) at --forward-rows rows: latency and achieved TFLOP/s, to find
    the row counts where the convolutions leave the matmul rate (part "forward");
  - sampling and forward rows per --conv-impls: "xla" (lax convolutions, cuDNN on the GPU) and/or
    "matmul" (each convolution one GEMM, jaxplan/nets/conv.py), same parameters;
  - the loss after the same number of steps in float32 and in bfloat16 (same init, data, rng).
Training data are synthetic smooth episodes (only speed is measured; --dataset FILE uses real data).

GPU:  python experiments/bench_training.py --out bench/
CPU:  python experiments/bench_training.py --out /tmp/bench --smoke
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.cli import positive_int
from jaxplan.data import Dataset, fit_normalizer
from jaxplan.diffusion import SamplerConfig, make_sampler, make_schedule, nfe_per_plan
from jaxplan.nets import CONV_IMPL_NAMES, count_params, dummy_unet_inputs, make_unet, unet_forward_flops
from jaxplan.planners.build import denoiser
from jaxplan.provenance import device_name
from jaxplan.training import (
    DiffuserTrainConfig,
    EnsembleTrainConfig,
    diffuser_chunk,
    diffuser_window_data,
    ensemble_chunk,
    ensemble_transitions,
    init_diffuser_state,
    init_ensemble_state,
    load_env_dataset,
)

DTYPES = ("float32", "bfloat16")


def synthetic_dataset(obs_dim: int, act_dim: int, episodes: int, length: int, seed: int = 0) -> Dataset:
    """Smooth random episodes (sums of sinusoids), all timeouts, for speed measurements."""
    rng = np.random.default_rng(seed)
    t = np.arange(length)[:, None]
    obs = np.concatenate(
        [np.sin(t * rng.uniform(0.01, 0.1, obs_dim) + rng.uniform(0, 6, obs_dim)) for _ in range(episodes)]
    ).astype(np.float32)
    n = episodes * length
    timeouts = np.zeros(n, bool)
    timeouts[np.arange(1, episodes + 1) * length - 1] = True
    return Dataset(
        observations=obs,
        actions=np.tanh(rng.normal(size=(n, act_dim))).astype(np.float32),
        rewards=rng.uniform(0, 3, n).astype(np.float32),
        terminals=np.zeros(n, bool),
        timeouts=timeouts,
    )


def timed(fn: Callable[[], Any], repeats: int) -> list[float]:
    """Wall seconds of ``repeats`` calls of ``fn`` (each blocked until ready), after one warm-up."""
    jax.block_until_ready(fn())
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        out.append(time.perf_counter() - t0)
    return out


def matmul_rate(n: int, dtype: str, precision: str | None, repeats: int) -> float:
    """Measured FLOP/s of an n x n x n matmul."""
    k1, k2 = jax.random.split(jax.random.key(0))
    a = jax.random.normal(k1, (n, n), jnp.float32).astype(dtype)
    b = jax.random.normal(k2, (n, n), jnp.float32).astype(dtype)
    f = jax.jit(lambda a, b: jnp.matmul(a, b, precision=precision))
    return 2.0 * n**3 / float(np.median(timed(lambda: f(a, b), repeats)))


def bench_train(chunk, state, data, steps_per_call: int, calls: int) -> dict[str, Any]:
    """steps/s of ``calls`` scanned chunks after a compile call, and the losses seen."""
    t0 = time.perf_counter()
    state, losses = chunk(state, data, steps_per_call)
    first = np.asarray(losses)
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        state, losses = chunk(state, data, steps_per_call)
        losses = np.asarray(losses)
        times.append(time.perf_counter() - t0)
    return {
        "steps_per_s": steps_per_call / float(np.median(times)),
        "first_call_s": compile_s,
        "steps": steps_per_call * (calls + 1),
        "loss_first_call": float(first.mean()),
        "loss_last_call": float(losses.mean()),
    }


def main(argv: list[str] | None = None) -> int:
    """Runs every measurement and writes bench_training.json and bench_training.md to --out."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--smoke", action="store_true", help="tiny sizes for a CPU check")
    p.add_argument("--env", default="hopper")
    p.add_argument("--dataset", help="D4RL .hdf5 file instead of synthetic data")
    p.add_argument("--dim", type=positive_int, default=None, help="U-Net dim (default 128; 8 with --smoke)")
    p.add_argument("--steps-per-call", type=positive_int, default=None)
    p.add_argument("--calls", type=positive_int, default=None)
    p.add_argument("--parts", default="diffusion,ensemble,sampling,forward",
                   help="comma list of diffusion, ensemble, sampling, forward")
    p.add_argument("--batches", type=positive_int, nargs="+", default=[32, 256], help="diffusion training batch sizes")
    p.add_argument("--dtypes", nargs="+", default=list(DTYPES), choices=DTYPES)
    p.add_argument("--sample-batches", type=positive_int, nargs="+", default=[1, 100], help="plan-sampling batch sizes")
    p.add_argument("--forward-rows", type=positive_int, nargs="+", default=[2, 20, 100, 200, 400, 2000],
                   help="rows per timed U-Net forward (a guided plan step of B episodes has 2B rows)")
    p.add_argument("--conv-impls", nargs="+", default=["xla"], choices=CONV_IMPL_NAMES,
                   help="how the U-Net's convolutions are computed in the sampling and forward rows")
    args = p.parse_args(argv)
    parts = set(args.parts.split(","))
    known = {"diffusion", "ensemble", "sampling", "forward"}
    if parts - known:
        p.error(f"unknown --parts {sorted(parts - known)}; valid: {sorted(known)}")
    smoke = args.smoke
    dd_base = DiffuserTrainConfig(env=args.env, grad_accum=1)
    if smoke:
        dd_base = dd_base.replace(horizon=8, diffusion_steps=5, dim=8, dim_mults=(1, 2))
    if args.dim:
        dd_base = dd_base.replace(dim=args.dim)
    ens_base = EnsembleTrainConfig(env=args.env, batch_size=256)
    if smoke:
        ens_base = ens_base.replace(members=2, hidden=(16, 16))
    spc = args.steps_per_call or (5 if smoke else 50)
    calls = args.calls or (2 if smoke else 5)
    repeats = 2 if smoke else 10
    dataset = (
        load_env_dataset(args.dataset, args.env)
        if args.dataset
        else synthetic_dataset(dd_base.obs_dim, dd_base.action_dim, 4 if smoke else 50, 50 if smoke else 1000)
    )
    normalizer = fit_normalizer("cdf", dataset.observations)
    windows = diffuser_window_data(dd_base, dataset, normalizer)
    transitions = ensemble_transitions(ens_base, dataset, normalizer)
    ucfg = dd_base.unet_config
    result: dict[str, Any] = {
        "device": device_name(),
        "jax": jax.__version__,
        "smoke": smoke,
        "unet": {"dim": ucfg.dim, "dim_mults": list(ucfg.dim_mults), "horizon": ucfg.horizon, "obs_dim": ucfg.obs_dim},
        "unet_params": count_params(jax.eval_shape(make_unet(ucfg).init, jax.random.key(0))),
        "ensemble": {"members": ens_base.members, "hidden": list(ens_base.hidden), "batch": ens_base.batch_size},
        "steps_per_call": spc,
        "sampling_steps": dd_base.diffusion_steps,
    }
    n = 256 if smoke else 8192
    result["matmul_flops_per_s"] = {
        "float32_default": matmul_rate(n, "float32", None, repeats),
        "float32_highest": matmul_rate(n, "float32", "highest", repeats),
        "bfloat16": matmul_rate(n, "bfloat16", None, repeats),
    }
    print(json.dumps(result["matmul_flops_per_s"]), flush=True)
    os.makedirs(args.out, exist_ok=True)

    def save() -> None:  # after every measurement, so a run cut short keeps what it measured
        with open(os.path.join(args.out, "bench_training.json"), "w") as f:
            json.dump(result, f, indent=2)
        with open(os.path.join(args.out, "bench_training.md"), "w") as f:
            f.write(markdown(result))

    result["diffusion_train"] = {}
    for batch in args.batches if "diffusion" in parts else ():
        for dtype in args.dtypes:
            cfg = dd_base.replace(batch_size=batch, compute_dtype=dtype)
            r = bench_train(diffuser_chunk(cfg), init_diffuser_state(cfg), windows, spc, calls)
            result["diffusion_train"][f"b{batch}_{dtype}"] = r
            print(f"diffusion batch {batch} {dtype}: {json.dumps(r)}", flush=True)
            save()

    result["ensemble_train"] = {}
    for dtype in args.dtypes if "ensemble" in parts else ():
        cfg = ens_base.replace(compute_dtype=dtype)
        r = bench_train(ensemble_chunk(cfg), init_ensemble_state(cfg), transitions, spc * 10, calls)
        result["ensemble_train"][dtype] = r
        print(f"ensemble {dtype}: {json.dumps(r)}", flush=True)
        save()

    flops_fwd = unet_forward_flops(ucfg, batch=1) if parts & {"sampling", "forward"} else None
    result["unet_forward_flops_b1"] = flops_fwd
    scfg = SamplerConfig(horizon=ucfg.horizon, obs_dim=ucfg.obs_dim, steps=dd_base.diffusion_steps)
    nfe = nfe_per_plan(scfg)
    params = make_unet(ucfg).init(jax.random.key(0))  # the same arrays under every conv_impl
    def rate_of(dtype: str) -> float:  # the matmul rate a dtype's convs and matmuls can reach
        return result["matmul_flops_per_s"]["bfloat16" if dtype == "bfloat16" else "float32_default"]

    def record(part: str, key: str, row: dict[str, Any]) -> None:
        result[part][key] = row
        print(f"{part} {key}: {json.dumps(row)}", flush=True)
        save()

    def variants():  # (key suffix, conv_impl, dtype, U-Net apply, its params cast once)
        for impl in args.conv_impls:
            for dtype in args.dtypes:
                yield (f"_{dtype}" + ("" if impl == "xla" else f"_{impl}"), impl, dtype) + denoiser(ucfg, params, impl, dtype)

    result["sampling"] = {}
    for suffix, impl, dtype, apply_fn, p_cast in variants() if "sampling" in parts else ():
        sample = jax.jit(make_sampler(apply_fn, make_schedule(scfg.steps), scfg))  # params cast outside the K-step scan
        for b in args.sample_batches:
            obs = jnp.zeros((b, ucfg.obs_dim), jnp.float32)
            lat = float(np.median(timed(lambda: sample(p_cast, jax.random.key(1), obs, 0.9), repeats)))
            flops = None if flops_fwd is None else flops_fwd * nfe * b
            floor = None if flops is None else flops / rate_of(dtype)
            record("sampling", f"b{b}{suffix}", {
                "dtype": dtype,
                "conv_impl": impl,
                "latency_s": lat,
                "nfe_per_plan": nfe,
                "flops_per_plan": flops,
                "floor_s": floor,
                "latency_over_floor": None if floor is None else lat / floor,
            })

    result["forward"] = {}
    for suffix, impl, dtype, apply_fn, p_cast in variants() if "forward" in parts else ():
        apply = jax.jit(apply_fn)
        for rows in args.forward_rows:
            inputs = dummy_unet_inputs(ucfg, rows)
            t0 = time.perf_counter()
            jax.block_until_ready(apply(p_cast, *inputs))  # the compile, timed apart
            compile_s = time.perf_counter() - t0
            lat = float(np.median(timed(lambda: apply(p_cast, *inputs), repeats)))
            achieved = None if flops_fwd is None else flops_fwd * rows / lat
            record("forward", f"r{rows}{suffix}", {
                "dtype": dtype,
                "conv_impl": impl,
                "latency_s": lat,
                "first_call_s": compile_s,
                "flops_per_s": achieved,
                "fraction_of_matmul_rate": None if achieved is None else achieved / rate_of(dtype),
            })

    save()
    print(markdown(result))
    return 0


def markdown(r: dict[str, Any]) -> str:
    """The results as markdown tables."""
    mm = r["matmul_flops_per_s"]
    lines = [
        f"Device: {r['device']} (jax {r['jax']}){' — SMOKE sizes, not a benchmark' if r['smoke'] else ''}. "
        f"U-Net dim {r['unet']['dim']} mults {tuple(r['unet']['dim_mults'])} H {r['unet']['horizon']}, "
        f"{r['unet_params'] / 1e6:.2f}M params; ensemble {r['ensemble']['members']} x {tuple(r['ensemble']['hidden'])}.",
        "",
        f"Matmul rate: float32 default {mm['float32_default'] / 1e12:.2f} TFLOP/s, float32 highest "
        f"{mm['float32_highest'] / 1e12:.2f}, bfloat16 {mm['bfloat16'] / 1e12:.2f}.",
        "",
        "| training | dtype | steps/s | loss, first call | loss after all steps (steps) |",
        "|---|---|---|---|---|",
    ]
    for key, v in r.get("diffusion_train", {}).items():
        b, dtype = key.split("_", 1)
        lines.append(
            f"| diffusion, batch {b[1:]} | {dtype} | {v['steps_per_s']:.1f} | {v['loss_first_call']:.4f} | "
            f"{v['loss_last_call']:.4f} ({v['steps']}) |"
        )
    for dtype, v in r.get("ensemble_train", {}).items():
        lines.append(
            f"| ensemble, batch {r['ensemble']['batch']} | {dtype} | {v['steps_per_s']:.1f} | "
            f"{v['loss_first_call']:.4f} | {v['loss_last_call']:.4f} ({v['steps']}) |"
        )
    lines += [
        "",
        f"| sampling (K = {r['sampling_steps']}, guided) | dtype | convolutions | latency | FLOPs / plan | floor | latency / floor |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, v in r.get("sampling", {}).items():
        b, dtype = key.split("_")[0], v.get("dtype", key.split("_", 1)[1])
        fl = "n/a" if v["flops_per_plan"] is None else f"{v['flops_per_plan'] / 1e9:.3g} GFLOP"
        floor = "n/a" if v["floor_s"] is None else f"{v['floor_s'] * 1e3:.2f} ms"
        ratio = "n/a" if v["latency_over_floor"] is None else f"{v['latency_over_floor']:.1f}x"
        lines.append(
            f"| B = {b[1:]} | {dtype} | {v.get('conv_impl', 'xla')} | {v['latency_s'] * 1e3:.1f} ms | {fl} | {floor} | {ratio} |"
        )
    if r.get("forward"):
        lines += ["", "| one U-Net forward, rows | dtype | convolutions | latency | TFLOP/s | of the matmul rate | first call s |",
                  "|---|---|---|---|---|---|---|"]
        for key, v in r["forward"].items():
            rows, dtype = key.split("_")[0], v.get("dtype", key.split("_", 1)[1])
            tf = "n/a" if v["flops_per_s"] is None else f"{v['flops_per_s'] / 1e12:.3g}"
            frac = "n/a" if v["fraction_of_matmul_rate"] is None else f"{v['fraction_of_matmul_rate']:.0%}"
            lines.append(
                f"| {rows[1:]} | {dtype} | {v.get('conv_impl', 'xla')} | {v['latency_s'] * 1e3:.2f} ms | {tf} | {frac} | "
                f"{v['first_call_s']:.1f} |"
            )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
