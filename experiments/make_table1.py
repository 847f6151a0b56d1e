"""Table I's rows from `evaluate.py` result files: docs/results/table1.json and a markdown table.

Each row is {"env", "dataset", "method", "return_mean", "return_se", "saved_nfe", "episodes",
"delta"} (returns normalized x100, saved_nfe a fraction) plus "source": the evaluate file, its
git commit, command arguments and device, and the training steps of the models it evaluated
(read from the manifest beside the checkpoint, where there is one). Methods outside Table I
(e.g. `dt`) are left out. When two files hold the same (env, dataset, method), the one with
more episodes wins; on a tie, the NLL ensemble's grid (DD, Static and the calibrated row also act
with an ensemble's mean action, so a dataset's MSE and NLL grids differ in them too).

Usage: python experiments/make_table1.py docs/results/evaluate_*.json --out docs/results/table1.json
  also draws Table I (ours beside the paper's, every dataset, saved NFE on each bar) into the --out
  file's .png; --from-table docs/results/table1.json redraws it from an existing table.
  --calibrated FILE: FILE's EA rows ran at a threshold calibrated to a saved-NFE target but given
  as a number (e.g. calibrated in an earlier run); they are listed as ea_calibrated, the source
  saying so ("listed_as_calibrated_from").
  --committed-as RUN=COMMITTED: a model the run read from RUN (e.g. a device call's fresh export in
  runs/device_models/) was committed, byte for byte, as COMMITTED; its training steps come from
  COMMITTED's manifest, and the source names both ("committed_as"). Runs since session 53 record
  each model file's sha256 (meta "model_sha256"): a path without a manifest is then looked up by its
  bytes among the committed models' manifests (source "found_by_sha256"), with no flag needed.
"""

from __future__ import annotations

import argparse
import functools
import json
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the checkout: sources name paths relative to it
MODELS = os.path.join(ROOT, "jaxplan", "assets", "models")
TABLE1_METHODS = ("dd", "static", "ea_mse", "ea_nll", "ea_calibrated")
PAPER = {  # METHOD.md §5, Table I: (normalized return, saved NFE) per (env, dataset, method)
    (env, ds, m): v
    for ds, env, row in [
        ("medium", "hopper", ((49.9, 0.0), (5.3, 0.987), (54.1, 0.853), (62.1, 0.911))),
        ("medium", "walker2d", ((74.5, 0.0), (3.9, 0.987), (74.8, 0.921), (52.5, 0.768))),
        ("medium-replay", "hopper", ((59.8, 0.0), (7.1, 0.987), (72.0, 0.690), (69.7, 0.170))),
        ("medium-replay", "walker2d", ((62.7, 0.0), (13.3, 0.987), (66.4, 0.913), (62.8, 0.906))),
        ("medium-expert", "hopper", ((110.0, 0.0), (57.3, 0.989), (109.0, 0.846), (109.1, 0.930))),
        ("medium-expert", "walker2d", ((78.8, 0.0), (15.6, 0.988), (83.1, 0.969), (80.4, 0.897))),
    ]
    for m, v in zip(("dd", "static", "ea_mse", "ea_nll"), row)
}


@functools.lru_cache(maxsize=None)
def manifest_files(folder: str) -> dict:
    """The "files" entries of a model folder's manifest.json ({} without one); read once per folder."""
    path = os.path.join(folder, "manifest.json")
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        return json.load(f).get("files", {})


@functools.lru_cache(maxsize=None)
def committed_by_sha256(models_dir: str) -> dict[str, str]:
    """{sha256: path} of every model file the manifests under `models_dir` list; read once per folder."""
    out = {}
    for name in sorted(os.listdir(models_dir)) if os.path.isdir(models_dir) else []:
        folder = os.path.join(models_dir, name)
        for file, entry in manifest_files(folder).items():
            if entry.get("sha256"):
                path = os.path.join(folder, file)
                inside = os.path.abspath(path).startswith(ROOT + os.sep)
                out[entry["sha256"]] = os.path.relpath(path, ROOT) if inside else path
    return out


def training_steps(checkpoint: str | None) -> dict | None:
    """The manifest's record (steps, device) for a checkpoint, or None if it has no manifest."""
    if not checkpoint:
        return None
    entry = manifest_files(os.path.dirname(checkpoint)).get(os.path.basename(checkpoint))
    if entry is None:
        return None
    return {k: entry[k] for k in ("steps", "paper_steps", "device") if k in entry}


def by_sha256(meta: dict, args: dict, models_dir: str) -> dict[str, str]:
    """{path the run read: committed path with the same bytes}, from the run's recorded model_sha256."""
    known = committed_by_sha256(models_dir)
    return {args[role]: known[sha] for role, sha in meta.get("model_sha256", {}).items()
            if args.get(role) and sha in known and training_steps(args[role]) is None}


def committed_paths(pairs: list[str]) -> dict[str, str]:
    """--committed-as's RUN=COMMITTED pairs as a dict; each COMMITTED must exist and match its manifest's sha256."""
    if not pairs:
        return {}
    from jaxplan.provenance import file_sha256  # only with --committed-as: the rest of the script needs no jax

    out = {}
    for pair in pairs:
        run, sep, committed = pair.partition("=")
        if not sep or not run or not committed:
            raise ValueError(f"--committed-as wants RUN=COMMITTED, got {pair!r}")
        want = manifest_files(os.path.dirname(committed)).get(os.path.basename(committed), {}).get("sha256")
        if want is None:
            raise ValueError(f"{committed}: no sha256 for it in {os.path.dirname(committed)}/manifest.json")
        got = file_sha256(committed)
        if got != want:
            raise ValueError(f"{committed}: sha256 {got[:12]}... is not its manifest's {want[:12]}...")
        out[run] = committed
    return out


def ensemble_read(method: str, args: dict) -> str | None:
    """The ensemble a row's planner read: a grid's one `ensemble` for every row; in an evaluate.py file
    the head's own for EA, and for DD and Static (whose actions come from an ensemble too) the one
    evaluate.py gives them, MSE before NLL."""
    if args.get("ensemble"):
        return args["ensemble"]
    mse, nll = args.get("ensemble_mse"), args.get("ensemble_nll")
    return {"ea_mse": mse, "ea_nll": nll, "ea_calibrated": nll or mse}.get(method, mse or nll)


def rows_from(path: str, as_calibrated: bool = False, committed_as: dict[str, str] | None = None,
              models_dir: str = MODELS) -> list[dict]:
    """Table I rows of one evaluate.py file, each with its source; `as_calibrated`: its EA rows become ea_calibrated.

    `committed_as` maps a model path the run read to the committed file with the same bytes (`committed_paths`);
    paths it does not map are looked up by the run's recorded sha256 among `models_dir`'s manifests.
    """
    with open(path) as f:
        data = json.load(f)
    if "meta" not in data or "rows" not in data:
        raise ValueError(f"{path}: not an evaluate.py result file (needs 'meta' and 'rows')")
    meta, args = data["meta"], data["meta"].get("args", {})
    found = {k: v for k, v in by_sha256(meta, args, models_dir).items() if k not in (committed_as or {})}
    committed_as = {**found, **(committed_as or {})}
    out = []
    for r in data["rows"]:
        if r["method"] not in TABLE1_METHODS:
            continue
        ens = ensemble_read(r["method"], args)
        dd_path = args.get("diffuser")
        mapped = {k: committed_as[k] for k in (dd_path, ens) if k in committed_as}
        relabel = as_calibrated and r["method"] in ("ea_mse", "ea_nll")
        out.append({
            "env": r["env"], "dataset": r.get("dataset") or args.get("dataset_name"), "method": "ea_calibrated" if relabel else r["method"],
            "return_mean": r["return_mean"], "return_se": r["return_se"], "saved_nfe": r["saved_nfe"],
            "episodes": r["episodes"],
            "delta": None if r["method"] == "static" else r["delta"],  # static: never replans by uncertainty
            "sample_dtype": args.get("sample_dtype", "float32"),  # --sample-dtype bfloat16 changes the plans a little
            "source": {
                "file": path, "commit": meta.get("commit"), "device": meta.get("device"), "seed": r.get("seed"),
                "ensemble_head": meta.get("ensemble_head"),
                "args": args, "calibration": r.get("calibration"),
                "diffuser_training": training_steps(committed_as.get(dd_path, dd_path)),
                "ensemble_training": training_steps(committed_as.get(ens, ens)),  # DD and Static take their actions from it too
                **({"listed_as_calibrated_from": r["method"]} if relabel else {}),
                **({"committed_as": mapped} if mapped else {}),
                **({"found_by_sha256": sorted(k for k in mapped if k in found)} if any(k in found for k in mapped) else {}),
            },
        })
    return out


def merge(rows: list[dict]) -> list[dict]:
    """One row per (env, dataset, method): the one with most episodes, on a tie the NLL grid's; sorted for reading."""
    best: dict[tuple, dict] = {}

    def rank(r: dict) -> tuple:
        return r["episodes"], r["source"].get("ensemble_head") == "nll"

    for r in rows:
        key = (r["env"], r["dataset"], r["method"])
        if key not in best or rank(r) > rank(best[key]):
            best[key] = r
    order = {m: i for i, m in enumerate(TABLE1_METHODS)}
    return sorted(best.values(), key=lambda r: (r["env"], r["dataset"] or "", order[r["method"]]))


def markdown(rows: list[dict]) -> str:
    """Table I as markdown, the paper's figures beside ours where METHOD.md gives them."""
    lines = ["| env | dataset | method | ours: return +- SE | saved NFE | episodes | delta | device | paper |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p = PAPER.get((r["env"], r["dataset"], r["method"]))
        delta = "inf" if r["delta"] is None else f"{r['delta']:.5g}"
        paper = f"{p[0]} / {100 * p[1]:.1f}%" if p else "-"
        device = r["source"]["device"] + ("" if r.get("sample_dtype", "float32") == "float32" else f", sampled in {r['sample_dtype']}")
        lines.append(f"| {r['env']} | {r['dataset']} | {r['method']} | {r['return_mean']:.1f} +- {r['return_se']:.1f} | "
                     f"{100 * r['saved_nfe']:.1f}% | {r['episodes']} | {delta} | {device} | {paper} |")
    return "\n".join(lines)


DATASETS = ("medium", "medium-replay", "medium-expert")
METHOD_LABELS = {"dd": "DD", "static": "Static", "ea_mse": "EA-MSE", "ea_nll": "EA-NLL", "ea_calibrated": "EA cal."}


def plot(rows: list[dict], path: str) -> None:
    """Table I as a figure: per env and dataset, our return +- SE per method (solid) beside the paper's (outline)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ours = {(r["env"], r["dataset"], r["method"]): r for r in rows}
    envs = ("hopper", "walker2d")
    fig, axes = plt.subplots(len(envs), len(DATASETS), figsize=(15, 7.5), sharey=True)
    x = range(len(TABLE1_METHODS))
    low = min([0.0] + [r["return_mean"] - r["return_se"] - 3 for r in rows])  # room for returns below zero
    for i, env in enumerate(envs):
        for j, ds in enumerate(DATASETS):
            ax = axes[i][j]
            paper = [PAPER.get((env, ds, m)) for m in TABLE1_METHODS]
            cited = [k for k, p in enumerate(paper) if p]  # the paper has no calibrated-threshold row
            ax.bar([k + 0.2 for k in cited], [paper[k][0] for k in cited], 0.4, fill=False, edgecolor="gray",
                   hatch="//", label="paper (V100)")
            got = [ours.get((env, ds, m)) for m in TABLE1_METHODS]
            have = [k for k, r in enumerate(got) if r]
            ax.bar([k - 0.2 for k in have], [got[k]["return_mean"] for k in have], 0.4,
                   yerr=[got[k]["return_se"] for k in have], color="tab:blue", capsize=3, label="ours")
            for k, (r, p) in enumerate(zip(got, paper)):
                if r:
                    ax.text(k - 0.2, r["return_mean"] + r["return_se"] + 2, f"{100 * r['saved_nfe']:.0f}%\n{r['episodes']} ep",
                            ha="center", fontsize=7, color="tab:blue")
                if p and TABLE1_METHODS[k] != "dd":
                    ax.text(k + 0.2, p[0] + 2, f"{100 * p[1]:.0f}%", ha="center", fontsize=7, color="gray")
            if not any(got):
                ax.text(0.5, 0.93, "no rows of ours yet", transform=ax.transAxes, ha="center", va="top", color="tab:red",
                        bbox={"facecolor": "white", "edgecolor": "none"})
            ax.set_xticks(list(x), [METHOD_LABELS[m] for m in TABLE1_METHODS], fontsize=8)
            ax.set_title(f"{env} {ds}", fontsize=10)
            ax.set_ylim(low, 125)
            if j == 0:
                ax.set_ylabel("normalized return")
    axes[0][0].legend(fontsize=8, loc="upper right")
    fig.suptitle("Table I: normalized return (bars; ours +- SE) and saved NFE (labels)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", help="evaluate.py JSON files")
    ap.add_argument("--calibrated", nargs="*", default=[], metavar="FILE",
                    help="evaluate.py files whose EA rows ran at a saved-NFE-calibrated threshold: listed as ea_calibrated")
    ap.add_argument("--committed-as", nargs="*", default=[], metavar="RUN=COMMITTED",
                    help="a model path a run read, and the committed file with the same bytes (its manifest gives the training steps)")
    ap.add_argument("--out", default="docs/results/table1.json")
    ap.add_argument("--from-table", metavar="JSON", help="redraw the figure (and reprint the table) from this table1.json instead")
    args = ap.parse_args()
    if bool(args.from_table) == bool(args.files or args.calibrated):
        ap.error("give evaluate.py files or --from-table, not both or neither")
    png = os.path.splitext(args.out)[0] + ".png"
    if args.from_table:
        with open(args.from_table) as f:
            rows = json.load(f)
        plot(rows, png)
        print(markdown(rows))
        print(f"drew {len(rows)} rows into {png}")
        return
    try:
        committed = committed_paths(args.committed_as)
    except ValueError as e:
        ap.error(str(e))
    rows = merge([r for path in args.files for r in rows_from(path, committed_as=committed)]
                 + [r for path in args.calibrated for r in rows_from(path, True, committed)])
    if not rows:
        raise SystemExit("no Table I rows (dd, static, ea_mse, ea_nll, ea_calibrated) in the files given")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(rows, f, indent=1)
    plot(rows, png)
    print(markdown(rows))
    print(f"wrote {len(rows)} rows to {args.out} and the figure to {png}")


if __name__ == "__main__":
    main()
