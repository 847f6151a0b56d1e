"""Shrinks the carried wheels for the device's 64 MiB tree: mujoco-mjx without its test data.

  python tools/device/slim_wheels.py [.whl]

mujoco_mjx-*.whl is 7.4 MB, 6.3 MB of which is `mujoco/mjx/test_data/` (the XML scenes of mjx's own
tests and `testspeed.py`; no module jaxplan imports reads it). The wheel is rewritten in place
without that folder, its RECORD lines dropped with it, so that the hopper-ME diffuser, an ensemble,
the six packed datasets and the wheels travel in one call. Running it again changes nothing.
"""

from __future__ import annotations

import glob
import os
import sys
import zipfile

DROP = "mujoco/mjx/test_data/"


def slim(path: str) -> tuple[int, int]:
    """Rewrites the wheel at `path` without DROP; returns (bytes before, bytes after)."""
    before = os.path.getsize(path)
    with zipfile.ZipFile(path) as z:
        if not any(i.filename.startswith(DROP) for i in z.infolist()):
            return before, before
        tmp = path + ".tmp"
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as out:
            for info in z.infolist():
                if info.filename.startswith(DROP):
                    continue
                data = z.read(info)
                if info.filename.endswith(".dist-info/RECORD"):
                    data = b"".join(l for l in data.splitlines(keepends=True) if not l.startswith(DROP.encode()))
                out.writestr(info, data)
    os.replace(tmp, path)
    return before, os.path.getsize(path)


def main() -> int:
    """Slims every mujoco_mjx wheel in the folder given (default .whl)."""
    folder = sys.argv[1] if len(sys.argv) > 1 else ".whl"
    wheels = glob.glob(os.path.join(folder, "mujoco_mjx-*.whl"))
    if not wheels:
        print(f"no mujoco_mjx wheel in {folder}/ (run tools/device/prepare.sh first)")
        return 1
    for w in wheels:
        a, b = slim(w)
        print(f"{os.path.basename(w)}: {a / 1e6:.1f} MB -> {b / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
