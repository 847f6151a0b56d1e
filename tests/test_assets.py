"""The committed model files: each matches its manifest's sha256 and loads as the env its folder names."""

import hashlib
import json
import pathlib

import pytest

from jaxplan.training import load_diffuser, load_ensemble
from jaxplan.training.dt import load_dt

MODELS = pathlib.Path(__file__).resolve().parents[1] / "jaxplan" / "assets" / "models"
ENTRIES = [(d, name) for d in sorted(MODELS.iterdir()) if (d / "manifest.json").exists()
           for name in json.loads((d / "manifest.json").read_text())["files"]]


def test_every_model_file_has_a_manifest_entry():
    listed = {(d.name, n) for d, n in ENTRIES}
    present = {(p.parent.name, p.name) for p in MODELS.glob("*/*.msgpack")}
    assert present == listed


@pytest.mark.parametrize("folder,name", ENTRIES, ids=[f"{d.name}/{n}" for d, n in ENTRIES])
def test_model_file_matches_manifest_and_env(folder, name):
    entry = json.loads((folder / "manifest.json").read_text())["files"][name]
    assert hashlib.sha256((folder / name).read_bytes()).hexdigest() == entry["sha256"]
    env = folder.name.split("-")[0]  # e.g. walker2d-medium-expert
    if name.startswith("ensemble"):
        config, _, _ = load_ensemble(str(folder / name))
        assert config.env == env and config.head == name.split("_")[1].split(".")[0]
    elif name.startswith("diffuser"):
        config, _, _ = load_diffuser(str(folder / name))
        assert config.env == env
    else:
        assert name.startswith("dt")
        config, _, _ = load_dt(str(folder / name))
        assert config.env == env


def test_manifest_thresholds_are_table1s():
    """A manifest's EA thresholds (the demo's) are the deltas of its dataset's Table I rows."""
    table1 = json.loads((MODELS.parents[2] / "docs" / "results" / "table1.json").read_text())
    named = 0
    for folder in sorted(MODELS.iterdir()):
        manifest = json.loads((folder / "manifest.json").read_text())
        if "ea_nll_delta" not in manifest:
            continue
        env, dataset = folder.name.split("-", 1)
        rows = {r["method"]: r["delta"] for r in table1 if (r["env"], r["dataset"]) == (env, dataset)}
        assert rows["ea_calibrated"] == pytest.approx(manifest["ea_nll_delta"]["value"])
        assert rows["ea_nll"] == pytest.approx(manifest["ea_nll_delta_selected"]["value"])
        named += 1
    assert named == 6  # every dataset has Table I rows and thresholds (session 49)
