"""Return against saved NFE for several `evaluate_grid.py` files of one dataset (e.g. two diffusers): one figure, one table.

  python experiments/compare_grids.py \\
      docs/results/evaluate_s55_grid_walker2d-medium-expert_nll_h100.json \\
      docs/results/s70/walker2d-medium-expert/grid_454k_nll/evaluate.json \\
      --labels "237,800 steps" "453,800 steps" --out docs/results/s70/walker2d-medium-expert/tradeoff.png

Each file is a curve of its reported episodes: DD (delta 0) at 0% saved, the thresholds, Static (delta inf)
at the far right, each point's delta beside it and its DD's return as a level line, with issue 6's
region (at least 85% saved) shaded. The table prints every grid point of every file side by side, with
its DD, the EA rows Table I's rules chose (validation return; saved NFE) and the first threshold the
reported episodes place at or past 85% saved.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Optional

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from choose_target_return import goal, load_grid  # noqa: E402  (one reader and one issue-6 test for the grid scripts)

GOAL_SAVED = 0.85  # issue 6's saved-NFE bar (choose_target_return.goal tests it with the 5-point one)


def read_grid(path: str) -> dict:
    """`load_grid`, as a clear exit for a file that is not an evaluate_grid.py result or whose grid does not start with DD."""
    try:
        g = load_grid(path)
    except (ValueError, KeyError, TypeError) as e:
        raise SystemExit(str(e) if isinstance(e, ValueError) else f"{path}: not an evaluate_grid.py result ({e!r})")
    if not g["grid"] or g["grid"][0].get("delta") not in (0, 0.0):
        raise SystemExit(f"{path}: its grid does not start with DD (delta 0)")
    return g


def first_past(grid: list[dict], saved: float = GOAL_SAVED) -> Optional[dict]:
    """The smallest threshold (Static excluded) whose reported saved NFE reaches `saved`, or None."""
    hits = [g for g in grid[1:] if g["delta"] is not None and g["reported"]["saved_nfe"] >= saved]
    return hits[0] if hits else None


def table(grids: list[dict], labels: list[str]) -> str:
    """Markdown: per file, DD, its chosen rows and every threshold's reported return and saved NFE."""
    lines = ["| grid | delta | return (reported) | saved NFE | episode length | note |", "|---|---|---|---|---|---|"]
    for g, label in zip(grids, labels):
        chosen = {r["method"]: r["delta"] for r in g["rows"] if r["method"].startswith("ea_")}
        dd = g["grid"][0]["reported"]
        past = first_past(g["grid"])
        for p in g["grid"]:
            rep, d = p["reported"], p["delta"]
            notes = [m for m, cd in chosen.items() if d is not None and cd is not None and abs(cd - d) < 1e-12]
            if d == 0:
                notes.append("dd")
            if d is None:
                notes.append("static")
            if p is past:
                notes.append("first >= 85% saved" + (" (within 5 of DD)" if goal(rep, dd)["within_5_of_reference_dd"] else ""))
            lines.append(f"| {label} | {'inf' if d is None else f'{d:g}'} | {rep['return_mean']:.1f} +- {rep['return_se']:.1f} | "
                         f"{rep['saved_nfe']:.1%} | {rep.get('mean_episode_length', float('nan')):.0f} | {', '.join(notes)} |")
    return "\n".join(lines)


def plot(grids: list[dict], labels: list[str], path: str, title: str) -> None:
    """Reported return against saved NFE, one curve per file, DD's return as its level line, the goal's region shaded."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for k, (g, label) in enumerate(zip(grids, labels)):
        pts = g["grid"]
        x = [100 * p["reported"]["saved_nfe"] for p in pts]
        y = [p["reported"]["return_mean"] for p in pts]
        se = [p["reported"]["return_se"] for p in pts]
        dev = g["meta"].get("device", "?")
        ax.errorbar(x, y, yerr=se, marker="o", ms=4, capsize=2, color=f"C{k}", label=f"{label} ({dev})")
        for p, xi, yi in zip(pts, x, y):
            ax.annotate("Static" if p["delta"] is None else f"{p['delta']:g}", (xi, yi), fontsize=6, xytext=(3, 3),
                        textcoords="offset points", color=f"C{k}")
        ax.axhline(y[0], color=f"C{k}", lw=0.8, ls="--", label=f"DD, {label}: {y[0]:.1f}")
    ax.axvspan(100 * GOAL_SAVED, 100, color="green", alpha=0.07, label="saved >= 85% (issue 6)")
    ax.set_xlabel("saved NFE (%)")
    ax.set_ylabel("normalized return (reported episodes)")
    ax.set_xlim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    """Reads the grids, draws the figure and prints the table."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("grids", nargs="+", help="evaluate_grid.py evaluate.json files (one target return each)")
    ap.add_argument("--labels", nargs="+", help="one per file (default: the file paths)")
    ap.add_argument("--title", default="", help="the figure's title (default: the first file's env and dataset)")
    ap.add_argument("--out", default="out/compare_grids.png", help="the figure (.png)")
    args = ap.parse_args(argv)
    labels = args.labels or args.grids
    if len(labels) != len(args.grids):
        ap.error(f"{len(args.grids)} files but {len(labels)} labels")
    if not args.out.endswith(".png"):
        ap.error("--out must be a .png path")
    grids = [read_grid(p) for p in args.grids]
    a = grids[0]["meta"].get("args", {})
    title = args.title or f"{a.get('env', '')} {a.get('dataset_name', '')}: return against saved NFE".strip()
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    plot(grids, labels, args.out, title)
    print(table(grids, labels))
    print(f"drew {len(grids)} grids into {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
