"""The return condition and threshold chosen together on validation seeds, from `evaluate_grid.py` runs.

  python experiments/choose_target_return.py \\
      docs/results/evaluate_s55_grid_walker2d-medium-expert_nll_h100.json \\
      docs/results/s56/grid_walker2d-medium-expert_nll_target0.7_h200.json ... --out DIR

Each file is one dataset's grid (DD, EA over thresholds, Static) at one `--target-return`: the return
the diffuser's plans are conditioned on. The paper fixes it at 0.9; this departs from the paper by
treating it as a second knob, chosen like delta on the validation episodes only. The rule: DD's
validation return at --reference-target (the paper's 0.9) is the reference; among every (target,
delta > 0) pair whose validation return is within --tolerance of it, the one with the most validation
saved NFE wins (ties: higher return, then lower delta). If none is within it, the reference target's
own `evaluate_grid.py` choice stands. The winner's reported-episode row is compared with DD's at the
reference target: issue 6's goal is EA within 5 points of DD while saving at least 85% of NFE.

The files must share env, dataset, ensemble head, models (sha256), seed and episode counts, so that
every target ran the same validation and reported episodes. Writes choose_target_return.json and a plot
(return against saved NFE, one curve per target, validation and reported side by side) into --out.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from jaxplan.planners.calibration import pick_most_saved_by_return
from jaxplan.provenance import run_meta

SAME = ("env", "dataset_name", "seed", "validation_episodes", "episodes", "steps")  # meta args every file must share


def load_grid(path: str) -> dict:
    """One evaluate_grid.py result: its meta, rows and whole grid, with its target return and head."""
    with open(path) as f:
        d = json.load(f)
    if "grid" not in d or "meta" not in d:
        raise ValueError(f"{path}: not an evaluate_grid.py result (no 'grid' or 'meta')")
    args = d["meta"].get("args", {})
    return {"path": path, "meta": d["meta"], "rows": d["rows"], "grid": d["grid"],
            "target_return": float(args.get("target_return", 0.9)), "head": d["meta"].get("ensemble_head")}


def check_same_runs(grids: list[dict], reference_target: float) -> None:
    """Raises ValueError unless the files are one dataset's grids, one per target, with the reference among them."""
    first = grids[0]
    for g in grids[1:]:
        for key in SAME:
            a, b = first["meta"]["args"].get(key), g["meta"]["args"].get(key)
            if a != b:
                raise ValueError(f"{g['path']}: {key} is {b!r}, but {first['path']} has {a!r}")
        if g["head"] != first["head"]:
            raise ValueError(f"{g['path']}: ensemble head {g['head']!r}, but {first['path']} has {first['head']!r}")
        sa, sb = first["meta"].get("model_sha256"), g["meta"].get("model_sha256")
        if sa and sb and sa != sb:
            raise ValueError(f"{g['path']}: models {sb}, but {first['path']} has {sa}")
    targets = [g["target_return"] for g in grids]
    if len(set(targets)) != len(targets):
        raise ValueError(f"one file per target return, got targets {targets}")
    if reference_target not in targets:
        raise ValueError(f"no file at the reference target {reference_target}; targets: {sorted(targets)}")


def choose(grids: list[dict], reference_target: float, tolerance: float) -> dict:
    """The chosen (target, delta), its reported and validation figures, and DD's at the reference target."""
    ref = next(g for g in grids if g["target_return"] == reference_target)
    ref_dd = ref["grid"][0]
    if ref_dd["delta"] != 0.0:
        raise ValueError(f"{ref['path']}: the grid's first row is not DD (delta 0)")
    cands = [(g, r) for g in grids for r in g["grid"] if r["delta"] not in (None, 0.0)]  # EA rows: 0 < delta < inf
    i = pick_most_saved_by_return(np.array([r["delta"] for _, r in cands]),
                                  np.array([r["validation"]["return_mean"] for _, r in cands]),
                                  np.array([r["validation"]["saved_nfe"] for _, r in cands]),
                                  ref_dd["validation"]["return_mean"], tolerance)
    head = ref["head"]
    if i >= 0:
        g, r = cands[i]
        rule = (f"most validation saved NFE among (target, delta) pairs within {tolerance} of DD's validation return "
                f"at target {reference_target}")
    else:  # nothing within tolerance: the reference target's own evaluate_grid.py choice
        g = ref
        ea = next(row for row in ref["rows"] if row["method"] == f"ea_{head}")
        r = next(row for row in ref["grid"] if row["delta"] == ea["delta"])
        rule = f"no pair within {tolerance} of DD's validation return: target {reference_target}'s own choice"
    return {"target_return": g["target_return"], "delta": r["delta"], "method": f"ea_{head}", "rule": rule,
            "reported": r["reported"], "validation": r["validation"], "device": g["meta"].get("device"), "file": g["path"],
            "reference_dd": {"target_return": reference_target, "reported": ref_dd["reported"],
                             "validation": ref_dd["validation"], "device": ref["meta"].get("device"), "file": ref["path"]}}


def per_target(grids: list[dict]) -> list[dict]:
    """Each target's DD and its own validation-chosen EA row (evaluate_grid.py's rule), by target."""
    out = []
    for g in sorted(grids, key=lambda g: -g["target_return"]):
        rows = {row["method"]: row for row in g["rows"]}
        ea = rows.get(f"ea_{g['head']}")
        out.append({"target_return": g["target_return"], "device": g["meta"].get("device"), "file": g["path"],
                    "commit": g["meta"].get("commit"), "dd": g["grid"][0]["reported"], "dd_validation": g["grid"][0]["validation"],
                    "ea_delta": ea and ea["delta"], "ea": ea and {k: ea[k] for k in ("return_mean", "return_se", "saved_nfe", "mean_episode_length")},
                    "ea_validation": ea and ea["validation"]})
    return out


def plot(grids: list[dict], chosen: dict, tolerance: float, path: str, title: str) -> None:
    """Return against saved NFE per target: validation (what the rule sees) and reported episodes, the choice starred."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    ref = chosen["reference_dd"]
    for ax, part in zip(axes, ("validation", "reported")):
        for k, g in enumerate(sorted(grids, key=lambda g: -g["target_return"])):
            rows = g["grid"]  # DD (delta 0), EA, Static (delta inf, stored as None)
            ax.plot([100 * r[part]["saved_nfe"] for r in rows], [r[part]["return_mean"] for r in rows], marker="o", ms=4,
                    color=f"C{k}", label=f"target {g['target_return']:g} ({g['meta'].get('device', '?')})")
            for r in rows:
                ax.annotate("inf" if r["delta"] is None else f"{r['delta']:g}", (100 * r[part]["saved_nfe"], r[part]["return_mean"]), fontsize=6,
                            xytext=(2, 2), textcoords="offset points", color=f"C{k}")
        level = ref[part]["return_mean"] - tolerance
        ax.axhline(ref[part]["return_mean"], color="k", lw=0.8, label=f"DD at target {ref['target_return']:g}")
        ax.axhline(level, color="k", lw=0.8, ls="--", label=f"DD - {tolerance:g}")
        if part == "reported":
            ax.axvspan(85, 100, ymin=0, ymax=1, color="green", alpha=0.06, label="saved >= 85% (issue 6)")
        ax.plot([100 * chosen[part]["saved_nfe"]], [chosen[part]["return_mean"]], marker="*", ms=14, color="k", ls="none",
                label=f"chosen: target {chosen['target_return']:g}, delta {chosen['delta']:g}")
        ax.set_xlabel("saved NFE (%)")
        ax.set_xlim(-2, 102)
        ax.set_title(f"{part} episodes", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("normalized return")
    axes[1].legend(fontsize=6, loc="lower left")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def goal(ea: dict, dd: dict) -> dict[str, bool]:
    """Issue 6's test of an EA row against a DD row, by part: within 5 normalized points of DD (or above), at least 85% saved."""
    return {"within_5_of_reference_dd": ea["return_mean"] >= dd["return_mean"] - 5.0, "saved_at_least_85": ea["saved_nfe"] >= 0.85}


def main(argv=None) -> int:
    """Reads the grids, chooses on validation, writes the JSON and the plot and prints a table."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("grids", nargs="+", help="evaluate_grid.py evaluate.json files, one per target return")
    ap.add_argument("--reference-target", type=float, default=0.9, help="the target whose DD is the reference (the paper's 0.9)")
    ap.add_argument("--tolerance", type=float, default=5.0, help="normalized points below DD's validation return EA may fall")
    ap.add_argument("--out", default="out/choose_target_return")
    args = ap.parse_args(argv)
    if args.tolerance < 0:
        ap.error(f"argument --tolerance: must be >= 0, got {args.tolerance}")
    try:
        grids = [load_grid(p) for p in args.grids]
        check_same_runs(grids, args.reference_target)
        chosen = choose(grids, args.reference_target, args.tolerance)
    except (OSError, ValueError, KeyError) as e:
        ap.error(str(e))
    rep, ref = chosen["reported"], chosen["reference_dd"]["reported"]
    met = goal(rep, ref)
    a = grids[0]["meta"]["args"]
    result = {"meta": run_meta(env=a.get("env"), dataset=a.get("dataset_name"), head=grids[0]["head"],
                               reference_target=args.reference_target, tolerance=args.tolerance, inputs=args.grids,
                               departure="the return condition is chosen on validation; the paper fixes it at 0.9"),
              "chosen": chosen, "goal": met, "targets": per_target(grids)}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "choose_target_return.json"), "w") as f:
        json.dump(result, f, indent=1)
    title = f"{a.get('env')} {a.get('dataset_name')} ({grids[0]['head'].upper()} ensemble): return condition and delta"
    plot(grids, chosen, args.tolerance, os.path.join(args.out, "choose_target_return.png"), title)
    print("| target | DD | EA's own delta | EA | saved NFE | device |")
    print("|---|---|---|---|---|---|")
    for t in result["targets"]:
        ea = t["ea"]
        ea_s = f"{ea['return_mean']:.1f} +- {ea['return_se']:.1f} | {ea['saved_nfe']:.1%}" if ea else "- | -"
        print(f"| {t['target_return']:g} | {t['dd']['return_mean']:.1f} +- {t['dd']['return_se']:.1f} | {t['ea_delta']} | {ea_s} | {t['device']} |")
    print(f"chosen: target {chosen['target_return']:g}, delta {chosen['delta']:g}: {rep['return_mean']:.1f} +- {rep['return_se']:.1f} "
          f"at {rep['saved_nfe']:.1%} saved (validation {chosen['validation']['return_mean']:.1f} at "
          f"{chosen['validation']['saved_nfe']:.1%}); DD at {args.reference_target:g}: {ref['return_mean']:.1f} +- {ref['return_se']:.1f}; "
          f"issue 6's goal " + ("met" if all(met.values()) else "not met (fails: " + ", ".join(k for k, v in met.items() if not v) + ")"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
