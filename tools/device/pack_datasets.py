"""Packs datasets small enough for the device's 64 MiB tree: gzip, and only what training reads.

  python tools/device/pack_datasets.py .data/*.hdf5 --out-dir .data/packed [--keep-next]

Each file is written to OUT_DIR under its own name with D4RL's five step arrays gzip-compressed
and the metadata kept; ``infos`` (qpos/qvel, read by nothing in training) are dropped, and so is
``next_observations`` unless --keep-next: the diffuser never reads it, and an ensemble trained
without it takes s_{t+1} from the next observation and leaves out each episode's last step
(jaxplan.data.windows.transition_arrays). The six jaxplan datasets (74 MiB) pack to about 24 MiB.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

from jaxplan.data import load_d4rl, save_d4rl


def main(argv=None) -> int:
    """Packs each input file into --out-dir and prints the sizes."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", help="D4RL-format .hdf5 files")
    p.add_argument("--out-dir", required=True)
    p.add_argument("--keep-next", action="store_true", help="keep next_observations")
    args = p.parse_args(argv)
    os.makedirs(args.out_dir, exist_ok=True)
    for path in args.files:
        out = os.path.join(args.out_dir, os.path.basename(path))
        if os.path.abspath(out) == os.path.abspath(path):
            raise SystemExit(f"{path}: --out-dir would overwrite the input")
        d = load_d4rl(path)
        packed = dataclasses.replace(d, infos={}, next_observations=d.next_observations if args.keep_next else None)
        save_d4rl(packed, out, compression="gzip")
        print(f"{out}: {os.path.getsize(path) / 2**20:.1f} -> {os.path.getsize(out) / 2**20:.1f} MiB, {len(d)} steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
