"""Table I at the validation-chosen return condition, from `choose_target_return.py` results.

  python experiments/make_target_table.py docs/results/s5*/choose_*/choose_target_return.json \\
      --out docs/results/table1_targets.json

Table I (`make_table1.py`) conditions every plan on the paper's normalized return of 0.9. Each
`choose_target_return.py` file (one dataset, one ensemble head, several targets run on the same
episodes) chose the target together with delta on validation seeds. This gathers those choices,
one dataset-head pair per file, into rows beside DD at the paper's 0.9 and DD at the chosen target:

  {"env", "dataset", "head", "method" ("dd" or "ea_<head>"), "target_return", "delta", "return_mean",
   "return_se", "saved_nfe", "episodes", "device", "source"}

and each EA row's "goal": issue 6's test (within 5 normalized points of DD while saving at least 85%
of NFE) against DD at 0.9 and against DD at the chosen target. Writes the JSON, a markdown table
(printed) and a figure beside the JSON (.png): per dataset and head, ours beside the paper's DD and EA.
A departure from the paper, which fixes the target; Table I itself stays at 0.9.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from make_table1 import PAPER  # noqa: E402  (the paper's Table I: one source for both tables)
from choose_target_return import goal  # noqa: E402  (issue 6's test: one definition for both scripts)

ORDER = ("medium", "medium-replay", "medium-expert")


def load_choice(path: str) -> dict:
    """One choose_target_return.py result; ValueError unless it holds a choice and every target's DD."""
    with open(path) as f:
        d = json.load(f)
    for key in ("meta", "chosen", "targets"):
        if key not in d:
            raise ValueError(f"{path}: not a choose_target_return.py result (no {key!r})")
    meta = d["meta"]
    for key in ("env", "dataset", "head", "reference_target"):
        if meta.get(key) is None:
            raise ValueError(f"{path}: its meta has no {key!r}")
    targets = {t["target_return"]: t for t in d["targets"]}
    for t in (meta["reference_target"], d["chosen"]["target_return"]):
        if t not in targets:
            raise ValueError(f"{path}: no DD at target {t} among its targets {sorted(targets)}")
    return {"path": path, "meta": meta, "chosen": d["chosen"], "targets": targets}


def dd_rows(rows: list[dict], ea: dict) -> list[dict]:
    """The DD rows of `ea`'s dataset-head pair: at the reference target, then at the chosen one if it differs."""
    return [r for r in rows if r["method"] == "dd" and (r["env"], r["dataset"], r["head"]) == (ea["env"], ea["dataset"], ea["head"])]


def rows_from(choice: dict) -> list[dict]:
    """DD at the reference target, DD at the chosen one (when it differs) and the chosen EA row."""
    m, c = choice["meta"], choice["chosen"]
    ref_t, t = m["reference_target"], c["target_return"]
    base = {"env": m["env"], "dataset": m["dataset"], "head": m["head"]}

    def row(method, target, delta, fig, grid):  # grid: the targets entry the figures come from
        return {**base, "method": method, "target_return": target, "delta": delta,
                **{k: fig[k] for k in ("return_mean", "return_se", "saved_nfe")},
                "episodes": fig.get("episodes", c["reported"].get("episodes")), "device": grid.get("device"),
                "source": {"file": choice["path"], "grid": grid.get("file"), "commit": grid.get("commit"), "rule": c.get("rule")}}

    ref, at = choice["targets"][ref_t], choice["targets"][t]
    out = [row("dd", ref_t, 0.0, ref["dd"], ref)]
    if t != ref_t:
        out.append(row("dd", t, 0.0, at["dd"], at))
    ea = row(c["method"], t, c["delta"], c["reported"], at)
    ea["goal"] = {f"vs_dd_at_{ref_t:g}": all(goal(c["reported"], ref["dd"]).values()),
                  "vs_dd_at_chosen_target": all(goal(c["reported"], at["dd"]).values())}
    return out + [ea]


def table(choices: list[dict]) -> list[dict]:
    """Every file's rows, ordered by env, dataset and head; ValueError on two files for one dataset-head pair."""
    seen = {}
    for ch in choices:
        key = (ch["meta"]["env"], ch["meta"]["dataset"], ch["meta"]["head"])
        if key in seen:
            raise ValueError(f"{ch['path']} and {seen[key]} both hold {' '.join(key)}: one file per dataset and head")
        seen[key] = ch["path"]
    rank = lambda ch: (ch["meta"]["env"], ORDER.index(ch["meta"]["dataset"]) if ch["meta"]["dataset"] in ORDER else 9, ch["meta"]["head"])
    return [r for ch in sorted(choices, key=rank) for r in rows_from(ch)]


def markdown(rows: list[dict]) -> str:
    """One line per dataset-head pair: DD at 0.9, the chosen target, DD there, EA there, the goal, the paper's."""
    lines = ["| dataset | head | DD at 0.9 | chosen target, delta | DD there | EA there | saved NFE | goal vs DD at 0.9 / at the target | paper DD / EA |",
             "|---|---|---|---|---|---|---|---|---|"]
    for ea in (r for r in rows if r["method"] != "dd"):
        same = dd_rows(rows, ea)
        ref, at = same[0], same[-1]
        paper_dd = PAPER.get((ea["env"], ea["dataset"], "dd"))
        paper_ea = PAPER.get((ea["env"], ea["dataset"], ea["method"]))
        paper = f"{paper_dd[0]:.1f} / {paper_ea[0]:.1f} at {paper_ea[1]:.1%}" if paper_dd and paper_ea else "-"
        g = list(ea["goal"].values())
        lines.append(f"| {ea['env']} {ea['dataset']} | {ea['head']} | {ref['return_mean']:.1f} +- {ref['return_se']:.1f} | "
                     f"{ea['target_return']:g}, {ea['delta']:g} | {at['return_mean']:.1f} +- {at['return_se']:.1f} | "
                     f"{ea['return_mean']:.1f} +- {ea['return_se']:.1f} | {ea['saved_nfe']:.1%} | "
                     f"{'met' if g[0] else 'not met'} / {'met' if g[1] else 'not met'} | {paper} |")
    return "\n".join(lines)


def plot(rows: list[dict], path: str) -> None:
    """Bars per dataset-head pair: the paper's DD and EA, ours DD at 0.9, DD and EA at the chosen target."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eas = [r for r in rows if r["method"] != "dd"]
    fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * len(eas) + 2), 4.2))
    width = 0.16
    labels = ["paper DD", "paper EA (same head)", "ours DD at 0.9", "ours DD at the chosen target", "ours EA at the chosen target"]
    for i, ea in enumerate(eas):
        same = dd_rows(rows, ea)
        paper_dd = PAPER.get((ea["env"], ea["dataset"], "dd"), (float("nan"), 0.0))
        paper_ea = PAPER.get((ea["env"], ea["dataset"], ea["method"]), (float("nan"), 0.0))
        bars = [(paper_dd[0], 0.0, None), (paper_ea[0], 0.0, paper_ea[1]), (same[0]["return_mean"], same[0]["return_se"], None),
                (same[-1]["return_mean"], same[-1]["return_se"], None), (ea["return_mean"], ea["return_se"], ea["saved_nfe"])]
        for k, (h, se, saved) in enumerate(bars):
            x = i + (k - 2) * width
            ax.bar(x, h, width, yerr=se or None, color=f"C{k}", alpha=0.45 if k < 2 else 0.9, label=labels[k] if i == 0 else None)
            if saved is not None and h == h:
                ax.annotate(f"{saved:.0%}", (x, max(h, 0)), xytext=(0, 2), textcoords="offset points", ha="center", fontsize=6)
    ax.set_xticks(range(len(eas)))
    ax.set_xticklabels([f"{r['env']} {r['dataset']}\n{r['head'].upper()}: target {r['target_return']:g}, delta {r['delta']:g}" for r in eas], fontsize=7)
    ax.set_ylabel("normalized return (saved NFE on EA bars)")
    ax.set_title("Table I at the return condition chosen on validation seeds (the paper fixes 0.9)", fontsize=9)
    ax.axhline(0, color="k", lw=0.5)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    """Reads the choices, writes the rows and the figure, prints the markdown table."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("choices", nargs="+", help="choose_target_return.json files, one per dataset and ensemble head")
    ap.add_argument("--out", default="out/table1_targets.json", help="the rows' JSON; the figure goes beside it (.png)")
    args = ap.parse_args(argv)
    if not args.out.endswith(".json"):
        ap.error(f"argument --out: a .json path, got {args.out!r}")
    try:
        rows = table([load_choice(p) for p in args.choices])
    except (OSError, ValueError, KeyError) as e:
        ap.error(str(e))
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(rows, f, indent=1)
    png = args.out[: -len(".json")] + ".png"
    plot(rows, png)
    print(markdown(rows))
    print(f"wrote {len(rows)} rows to {args.out} and the figure to {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
