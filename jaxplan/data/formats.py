"""Reading and writing datasets: D4RL's flat HDF5 files and local Minari dataset directories.

Every loader validates what it read and raises DatasetError naming the file and the problem.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from jaxplan.data.dataset import Dataset, DatasetError, as_flags, first_nonfinite_index

__all__ = ["load_d4rl", "save_d4rl", "load_minari", "D4RL_REQUIRED_KEYS", "MINARI_REQUIRED_KEYS"]

D4RL_REQUIRED_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts")
MINARI_REQUIRED_KEYS = ("observations", "actions", "rewards", "terminations", "truncations")
_D4RL_KNOWN = set(D4RL_REQUIRED_KEYS) | {"next_observations", "infos", "metadata"}
_EPISODE_RE = re.compile(r"episode_(\d+)")


# ----------------------------------------------------------------------------- helpers


def _open(path: str | os.PathLike, mode: str, source: str) -> h5py.File:
    """Opens an HDF5 file, turning 'not an HDF5 file' into a DatasetError naming it."""
    if mode == "r" and not Path(path).is_file():
        raise FileNotFoundError(f"{source}: no such file")
    try:
        return h5py.File(path, mode)
    except OSError as e:
        raise DatasetError(f"{source}: cannot open as HDF5 ({e})") from e


def _read_value(dset: h5py.Dataset) -> Any:
    """Reads a dataset whole; strings come back as str (or a str array)."""
    if h5py.check_string_dtype(dset.dtype) is not None:
        value = dset.asstr()[()]
        return value if isinstance(value, str) else np.asarray(value, dtype=str)
    return dset[()]


def _plain_attr(value: Any) -> Any:
    """Decodes bytes attributes to str; leaves everything else as h5py returned it."""
    if isinstance(value, (bytes, np.bytes_)):
        return value.decode("utf-8")
    return value


def _flatten_datasets(group: h5py.Group) -> dict[str, h5py.Dataset]:
    """All datasets below ``group``, keyed by their path relative to it ('/'-joined)."""
    found: dict[str, h5py.Dataset] = {}
    group.visititems(lambda name, obj: found.__setitem__(name, obj) if isinstance(obj, h5py.Dataset) else None)
    return found


def _read_metadata(group: h5py.Group, source: str) -> dict[str, Any]:
    """Flattens a metadata group: datasets and group attributes, nested keys joined with '/'."""
    meta: dict[str, Any] = {k: _read_value(d) for k, d in _flatten_datasets(group).items()}
    groups = {"": group}
    group.visititems(lambda name, obj: groups.__setitem__(name, obj) if isinstance(obj, h5py.Group) else None)
    for prefix, g in groups.items():
        for attr, value in g.attrs.items():
            key = f"{prefix}/{attr}" if prefix else attr
            if key in meta:
                raise DatasetError(f"{source}: metadata key '{key}' is both a dataset and an attribute")
            meta[key] = _plain_attr(value)
    return meta


def _read_required(f: h5py.File, key: str, source: str) -> np.ndarray:
    """Reads a top-level dataset that must exist."""
    if key not in f:
        raise DatasetError(f"{source}: missing required key '{key}' (found {sorted(f.keys())})")
    if not isinstance(f[key], h5py.Dataset):
        raise DatasetError(f"{source}: '{key}' is a group, expected a dataset")
    return f[key][()]


def _squeeze_column(x: np.ndarray) -> np.ndarray:
    """[N, 1] -> [N] (some files store per-step scalars as a column); anything else unchanged."""
    return x[:, 0] if x.ndim == 2 and x.shape[1] == 1 else x


def _write_value(group: h5py.Group, key: str, value: Any, source: str) -> None:
    """Writes one metadata value as a dataset at ``key`` (intermediate groups made by h5py)."""
    if value is None:
        raise DatasetError(f"{source}: metadata '{key}' is None, which HDF5 cannot store")
    if isinstance(value, dict):
        for sub, v in value.items():
            _write_value(group, f"{key}/{sub}", v, source)
        return
    if isinstance(value, (bytes, np.bytes_)):
        value = value.decode("utf-8")
    data = np.asarray(value) if not isinstance(value, str) else value
    try:
        if isinstance(data, np.ndarray) and data.dtype.kind in "UO":
            group.create_dataset(key, data=data.astype(object), dtype=h5py.string_dtype())
        else:
            group.create_dataset(key, data=data)
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{source}: cannot write metadata '{key}' ({e})") from e


# ----------------------------------------------------------------------------- D4RL


def load_d4rl(path: str | os.PathLike, obs_dim: int | None = None, action_dim: int | None = None) -> Dataset:
    """Reads a D4RL HDF5 file (e.g. ``hopper-medium-v2.hdf5``) into a validated Dataset.

    Top-level datasets other than the D4RL keys are kept, not dropped: in ``infos`` when
    they have one row per step, else in ``metadata``. Root attributes go to ``metadata``.

    Args:
      path: the .hdf5 file.
      obs_dim: expected observation size (None: any).
      action_dim: expected action size (None: any).

    Returns:
      The Dataset; ``next_observations`` is None when the file has none (old files).

    Raises:
      DatasetError: missing required key, mismatched lengths, NaN/inf, wrong sizes; the
        message names the file.
    """
    source = str(path)
    with _open(path, "r", source) as f:
        core = {k: _read_required(f, k, source) for k in D4RL_REQUIRED_KEYS}
        next_obs = f["next_observations"][()] if "next_observations" in f else None
        infos: dict[str, np.ndarray] = {}
        if "infos" in f:
            if not isinstance(f["infos"], h5py.Group):
                raise DatasetError(f"{source}: 'infos' is a dataset, expected a group")
            infos = {k: np.asarray(_read_value(d)) for k, d in _flatten_datasets(f["infos"]).items()}
        metadata = {}
        if "metadata" in f:
            if not isinstance(f["metadata"], h5py.Group):
                raise DatasetError(f"{source}: 'metadata' is a dataset, expected a group")
            metadata = _read_metadata(f["metadata"], source)
        n = core["observations"].shape[0] if core["observations"].ndim else -1
        for name, d in _flatten_datasets(f).items():
            if name.split("/")[0] in _D4RL_KNOWN:
                continue
            value = _read_value(d)
            target = infos if np.ndim(value) >= 1 and np.shape(value)[0] == n else metadata
            if name in target:
                raise DatasetError(f"{source}: key '{name}' found twice (top level and a group)")
            target[name] = value
        for attr, value in f.attrs.items():
            if attr in metadata:
                raise DatasetError(f"{source}: root attribute '{attr}' collides with metadata '{attr}'")
            metadata[attr] = _plain_attr(value)
    dataset = Dataset(
        observations=core["observations"],
        actions=core["actions"],
        rewards=_squeeze_column(core["rewards"]),
        terminals=as_flags(_squeeze_column(core["terminals"]), "terminals", source),
        timeouts=as_flags(_squeeze_column(core["timeouts"]), "timeouts", source),
        next_observations=next_obs,
        infos=infos,
        metadata=metadata,
    )
    return dataset.validate(obs_dim=obs_dim, action_dim=action_dim, source=source)


def save_d4rl(dataset: Dataset, path: str | os.PathLike, compression: str | None = None) -> None:
    """Writes ``dataset`` in D4RL's layout (plus a ``metadata`` group); load_d4rl reads it back exactly.

    Args:
      dataset: what to write.
      path: the .hdf5 file (overwritten).
      compression: None (D4RL's own files) or ``"gzip"``: the per-step arrays are written
        gzip-compressed with HDF5's byte shuffle (any h5py reads them; a jaxplan dataset
        shrinks to about half).
    """
    source = str(path)
    if compression not in (None, "gzip"):
        raise DatasetError(f"{source}: compression must be None or 'gzip', got {compression!r}")
    dataset.validate(source=source)
    packed = {} if compression is None else {"compression": "gzip", "compression_opts": 4, "shuffle": True}
    with _open(path, "w", source) as f:
        for key in D4RL_REQUIRED_KEYS:
            f.create_dataset(key, data=getattr(dataset, key), **packed)
        if dataset.next_observations is not None:
            f.create_dataset("next_observations", data=dataset.next_observations, **packed)
        infos = f.create_group("infos")
        for key, value in dataset.infos.items():
            _write_value(infos, key, value, source)
        meta = f.create_group("metadata")
        for key, value in dataset.metadata.items():
            _write_value(meta, key, value, source)


# ----------------------------------------------------------------------------- Minari


def _minari_file(path: str | os.PathLike) -> Path:
    """The ``main_data.hdf5`` of a Minari dataset directory (or the file itself)."""
    p = Path(path)
    if p.is_file():
        return p
    for candidate in (p / "data" / "main_data.hdf5", p / "main_data.hdf5"):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"{p}: neither a file nor a Minari directory with data/main_data.hdf5")


def _episode_names(f: h5py.File, source: str) -> list[str]:
    """Episode group names sorted by their integer id (episode_2 before episode_10)."""
    names = []
    for name in f.keys():
        if not _EPISODE_RE.fullmatch(name):
            raise DatasetError(f"{source}: unexpected top-level member '{name}' (expected episode_<id> groups)")
        names.append(name)
    if not names:
        raise DatasetError(f"{source}: no episode_<id> groups")
    return sorted(names, key=lambda s: int(_EPISODE_RE.fullmatch(s).group(1)))


def _read_minari_episode(g: h5py.Group, where: str) -> dict[str, Any]:
    """One episode's arrays, checked for keys and lengths; flags converted to bool."""
    out: dict[str, Any] = {}
    for key in MINARI_REQUIRED_KEYS:
        if key not in g:
            raise DatasetError(f"{where}: missing required key '{key}' (found {sorted(g.keys())})")
        if not isinstance(g[key], h5py.Dataset):
            raise DatasetError(f"{where}: '{key}' is a group (dict spaces are not supported)")
        out[key] = g[key][()]
    obs = out["observations"]
    steps = int(out["actions"].shape[0]) if out["actions"].ndim else -1
    if obs.ndim < 1 or obs.shape[0] != steps + 1:
        raise DatasetError(
            f"{where}: 'observations' has {obs.shape[0] if obs.ndim else 0} rows, expected "
            f"len(actions) + 1 = {steps + 1}"
        )
    for key in ("rewards", "terminations", "truncations"):
        out[key] = _squeeze_column(out[key])
        if out[key].ndim != 1 or out[key].shape[0] != steps:
            raise DatasetError(f"{where}: '{key}' has shape {out[key].shape}, expected ({steps},)")
        if key != "rewards":
            out[key] = as_flags(out[key], key, where)
    for key in ("observations", "actions", "rewards"):
        bad = first_nonfinite_index(np.asarray(out[key]))
        if bad is not None:
            raise DatasetError(f"{where}: '{key}' holds NaN or inf; first bad step {bad}")
    if "total_steps" in g.attrs and int(g.attrs["total_steps"]) != steps:
        raise DatasetError(f"{where}: attribute total_steps={int(g.attrs['total_steps'])} but {steps} actions")
    infos: dict[str, np.ndarray] = {}
    if "infos" in g:
        for key, d in _flatten_datasets(g["infos"]).items():
            value = np.asarray(_read_value(d))
            rows = value.shape[0] if value.ndim else -1
            if rows == steps + 1:  # Minari records the reset info too: align with observations
                infos[key], infos[f"next_{key}"] = value[:-1], value[1:]
            elif rows == steps:
                infos[key] = value
            else:
                raise DatasetError(f"{where}: 'infos/{key}' has {rows} rows, expected {steps} or {steps + 1}")
    out["infos"] = infos
    return out


def load_minari(path: str | os.PathLike, obs_dim: int | None = None, action_dim: int | None = None) -> Dataset:
    """Reads a local Minari dataset into D4RL's flat layout, with ``next_observations``.

    Episodes are read in numeric id order. Each episode's last step keeps its recorded
    termination/truncation flags; when it has neither (a recording cut short), it is
    marked as a timeout, never as a terminal (so no termination penalty applies), and its
    id is listed in ``metadata['minari/unflagged_end_episode_ids']``. Infos recorded at
    reset (L + 1 rows) become ``infos[key]`` (aligned with observations) and
    ``infos['next_' + key]`` (aligned with next_observations). No step is dropped.

    Args:
      path: the dataset directory (holding ``data/main_data.hdf5``) or the file itself.
      obs_dim: expected observation size (None: any).
      action_dim: expected action size (None: any).

    Returns:
      The validated Dataset; root attributes of the file are in ``metadata['minari/<attr>']``.

    Raises:
      DatasetError: a missing key, inconsistent lengths, flags before an episode's end,
        NaN/inf, wrong sizes; the message names the file and the episode.
    """
    file = _minari_file(path)
    source = str(file)
    parts: list[dict[str, Any]] = []
    ids: list[int] = []
    unflagged: list[int] = []
    empty: list[int] = []
    with _open(file, "r", source) as f:
        for name in _episode_names(f, source):
            where = f"{source} [{name}]"
            ep = _read_minari_episode(f[name], where)
            ep_id = int(_EPISODE_RE.fullmatch(name).group(1))
            steps = ep["actions"].shape[0]
            if steps == 0:
                empty.append(ep_id)
                continue
            flags = ep["terminations"] | ep["truncations"]
            if flags[:-1].any():
                first = int(np.argmax(flags[:-1]))
                raise DatasetError(
                    f"{where}: termination/truncation set at step {first} before the episode's last step {steps - 1}"
                )
            if not flags[-1]:
                ep["truncations"] = ep["truncations"].copy()
                ep["truncations"][-1] = True
                unflagged.append(ep_id)
            if parts and set(ep["infos"]) != set(parts[0]["infos"]):
                raise DatasetError(
                    f"{where}: infos keys {sorted(ep['infos'])} differ from the first episode's {sorted(parts[0]['infos'])}"
                )
            parts.append(ep)
            ids.append(ep_id)
        metadata: dict[str, Any] = {f"minari/{k}": _plain_attr(v) for k, v in f.attrs.items()}
    if not parts:
        raise DatasetError(f"{source}: every episode is empty")
    metadata.update(
        {
            "source_format": "minari",
            "minari/episode_ids": np.array(ids, np.int64),
            "minari/unflagged_end_episode_ids": np.array(unflagged, np.int64),
            "minari/empty_episode_ids": np.array(empty, np.int64),
        }
    )

    def cat(key: str, pick=lambda a: a) -> np.ndarray:
        try:
            return np.concatenate([pick(p[key]) for p in parts])
        except ValueError as e:
            raise DatasetError(f"{source}: episodes disagree on the shape of '{key}' ({e})") from e

    try:
        infos = {k: np.concatenate([p["infos"][k] for p in parts]) for k in parts[0]["infos"]}
    except ValueError as e:
        raise DatasetError(f"{source}: episodes disagree on the shape of an info ({e})") from e
    dataset = Dataset(
        observations=cat("observations", lambda a: a[:-1]),
        actions=cat("actions"),
        rewards=cat("rewards"),
        terminals=cat("terminations"),
        timeouts=cat("truncations"),
        next_observations=cat("observations", lambda a: a[1:]),
        infos=infos,
        metadata=metadata,
    )
    return dataset.validate(obs_dim=obs_dim, action_dim=action_dim, source=source)
