"""Dataset episode bookkeeping and validation; D4RL and Minari file reading and writing."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from jaxplan.data import Dataset, DatasetError, concatenate, load_d4rl, load_minari, save_d4rl

OBS, ACT = 3, 2


def _arrays(n: int = 10, seed: int = 0) -> dict[str, np.ndarray]:
    """D4RL-style arrays: episodes [0, 4) terminal, [4, 7) timeout, [7, 10) unflagged tail."""
    rng = np.random.default_rng(seed)
    terminals = np.zeros(n, bool)
    timeouts = np.zeros(n, bool)
    terminals[3] = True
    timeouts[6] = True
    obs = rng.normal(size=(n, OBS)).astype(np.float32)
    return {
        "observations": obs,
        "actions": rng.uniform(-1, 1, size=(n, ACT)).astype(np.float32),
        "rewards": rng.normal(size=n).astype(np.float32),
        "terminals": terminals,
        "timeouts": timeouts,
        "next_observations": obs + 1.0,
    }


def _write_d4rl(path, drop: str | None = None, **override) -> None:
    """Writes a D4RL-layout file by hand (infos, nested metadata, attrs), optionally broken."""
    arrays = {**_arrays(), **override}
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            if key != drop:
                f.create_dataset(key, data=value)
        f.create_dataset("infos/qpos", data=np.arange(40, dtype=np.float64).reshape(10, 4))
        f.create_dataset("infos/qvel", data=np.ones((10, 3)))
        f.create_dataset("metadata/algorithm", data=np.bytes_(b"SAC"))
        f.create_dataset("metadata/iteration", data=np.int64(7))
        f.create_dataset("metadata/policy/fc0/weight", data=np.eye(2, dtype=np.float32))
        f["metadata/policy"].attrs["nonlinearity"] = "relu"
        f["metadata"].attrs["seed"] = 3


def _dataset() -> Dataset:
    a = _arrays()
    return Dataset(**a, infos={"qpos": np.zeros((10, 4))}, metadata={"name": "toy", "scale": 2.5})


# ----------------------------------------------------------------------------- Dataset


def test_episode_bookkeeping():
    d = _dataset()
    assert len(d) == 10 and d.num_episodes == 3
    np.testing.assert_array_equal(d.episode_starts, [0, 4, 7])
    np.testing.assert_array_equal(d.episode_ends, [4, 7, 10])
    np.testing.assert_array_equal(d.episode_lengths, [4, 3, 3])
    np.testing.assert_array_equal(d.episode_terminated, [True, False, False])
    np.testing.assert_allclose(d.episode_returns, [d.rewards[s:e].sum() for s, e in [(0, 4), (4, 7), (7, 10)]], rtol=1e-6)
    ep = d.episode(1)
    assert len(ep) == 3 and ep.timeouts[-1] and ep.infos["qpos"].shape == (3, 4)
    np.testing.assert_array_equal(d.episode(-1).observations, d.observations[7:])
    with pytest.raises(IndexError, match="3 episodes"):
        d.episode(3)


def test_flagged_last_step_makes_no_extra_episode():
    a = _arrays()
    a["timeouts"][-1] = True
    assert Dataset(**a).num_episodes == 3


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda a: a.update(rewards=a["rewards"][:9]), "different lengths.*rewards=9"),
        (lambda a: a.update(actions=a["actions"][:, 0]), "'actions' must have rank 2"),
        (lambda a: a["observations"].__setitem__((5, 1), np.nan), "'observations'.*first bad index 5"),
        (lambda a: a["rewards"].__setitem__(2, np.inf), "'rewards'.*first bad index 2"),
        (lambda a: a.update(next_observations=a["next_observations"][:, :2]), "next_observations"),
    ],
)
def test_validate_names_source_and_problem(change, match):
    a = _arrays()
    change(a)
    with pytest.raises(DatasetError, match=f"my-source: .*{match}"):
        Dataset(**a).validate(source="my-source")


def test_validate_sizes_and_flags():
    d = _dataset()
    assert d.validate(obs_dim=OBS, action_dim=ACT) is d
    with pytest.raises(DatasetError, match="observations have size 3, expected 11"):
        d.validate(obs_dim=11)
    with pytest.raises(DatasetError, match="actions have size 2, expected 6"):
        d.validate(action_dim=6)
    a = _arrays()
    a["terminals"] = a["terminals"].astype(np.float32) * 0.5
    with pytest.raises(DatasetError, match="'terminals' must hold only 0/1"):
        Dataset(**a)


def test_concatenate_keeps_everything_and_marks_boundary():
    d = _dataset()
    e = Dataset(**_arrays(seed=1), infos={"qpos": np.ones((10, 4))}, metadata={"name": "other"})
    c = concatenate([d, e])
    assert len(c) == 20 and c.num_episodes == 6  # d's unflagged tail does not merge with e's first episode
    np.testing.assert_array_equal(c.observations, np.concatenate([d.observations, e.observations]))
    np.testing.assert_array_equal(c.metadata["concatenate/boundary_timeouts"], [9])
    assert c.timeouts[9] and not d.timeouts[9]  # inputs untouched
    assert c.metadata["part0/name"] == "toy" and c.metadata["part1/name"] == "other"
    with pytest.raises(DatasetError, match="infos keys"):
        concatenate([d, Dataset(**_arrays())])


# ----------------------------------------------------------------------------- D4RL


def test_load_d4rl_reads_layout(tmp_path):
    path = tmp_path / "hopper-toy-v2.hdf5"
    _write_d4rl(path)
    d = load_d4rl(path, obs_dim=OBS, action_dim=ACT)
    a = _arrays()
    for key in a:
        np.testing.assert_array_equal(getattr(d, key), a[key])
    assert d.terminals.dtype == np.bool_ and d.num_episodes == 3
    assert set(d.infos) == {"qpos", "qvel"} and d.infos["qpos"].dtype == np.float64
    assert d.metadata["algorithm"] == "SAC" and d.metadata["iteration"] == 7
    np.testing.assert_array_equal(d.metadata["policy/fc0/weight"], np.eye(2))
    assert d.metadata["policy/nonlinearity"] == "relu" and d.metadata["seed"] == 3


def test_save_d4rl_rejects_unknown_compression(tmp_path):
    src = tmp_path / "a.hdf5"
    _write_d4rl(src)
    with pytest.raises(DatasetError, match="compression"):
        save_d4rl(load_d4rl(src), tmp_path / "b.hdf5", compression="lzf")


def test_load_d4rl_without_next_observations(tmp_path):
    path = tmp_path / "old.hdf5"
    _write_d4rl(path, drop="next_observations")
    assert load_d4rl(path).next_observations is None


@pytest.mark.parametrize("compression", [None, "gzip"])
def test_d4rl_round_trip_exact(tmp_path, compression):
    src = tmp_path / "a.hdf5"
    _write_d4rl(src)
    d = load_d4rl(src)
    out = tmp_path / "b.hdf5"
    save_d4rl(d, out, compression=compression)
    with h5py.File(out) as f:
        assert f["observations"].compression == compression
    r = load_d4rl(out)
    for key in ("observations", "actions", "rewards", "terminals", "timeouts", "next_observations"):
        x, y = getattr(d, key), getattr(r, key)
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    assert set(r.infos) == set(d.infos)
    for key in d.infos:
        assert r.infos[key].dtype == d.infos[key].dtype
        np.testing.assert_array_equal(r.infos[key], d.infos[key])
    assert set(r.metadata) == set(d.metadata)
    for key, value in d.metadata.items():
        np.testing.assert_array_equal(r.metadata[key], value)
        assert type(r.metadata[key]) is type(value)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"drop": "timeouts"}, "missing required key 'timeouts'"),
        ({"rewards": np.zeros(9, np.float32)}, "different lengths.*rewards=9"),
        ({"observations": np.full((10, OBS), np.nan, np.float32)}, "'observations' holds NaN.*index 0"),
        ({"terminals": np.full(10, 2.0)}, "'terminals' must hold only 0/1"),
    ],
)
def test_load_d4rl_broken_files(tmp_path, kwargs, match):
    path = tmp_path / "broken.hdf5"
    _write_d4rl(path, **kwargs)
    with pytest.raises(DatasetError, match=match) as info:
        load_d4rl(path)
    assert str(path) in str(info.value)


def test_load_d4rl_wrong_obs_size_and_not_hdf5(tmp_path):
    path = tmp_path / "x.hdf5"
    _write_d4rl(path)
    with pytest.raises(DatasetError, match=f"{path}: observations have size 3, expected 11"):
        load_d4rl(path, obs_dim=11)
    junk = tmp_path / "junk.hdf5"
    junk.write_text("not hdf5")
    with pytest.raises(DatasetError, match="junk.hdf5: cannot open as HDF5"):
        load_d4rl(junk)
    with pytest.raises(FileNotFoundError):
        load_d4rl(tmp_path / "absent.hdf5")


# ----------------------------------------------------------------------------- Minari


def _write_minari(root, lengths=(3, 2, 4), flags=None, drop=None, obs_dim=OBS, nan_in=None) -> None:
    """Writes ``root/data/main_data.hdf5`` with episodes named so lexicographic order is wrong."""
    ids = list(range(len(lengths)))
    if len(lengths) >= 3:
        ids[-1] = 10  # "episode_10" sorts before "episode_2" lexicographically
    flags = flags or ["term", "trunc", "none"][: len(lengths)]
    (root / "data").mkdir(parents=True)
    with h5py.File(root / "data" / "main_data.hdf5", "w") as f:
        f.attrs["dataset_id"] = "toy/hopper-v0"
        f.attrs["total_episodes"] = len(lengths)
        for ep_id, length, flag in zip(ids, lengths, flags):
            g = f.create_group(f"episode_{ep_id}")
            g.attrs["total_steps"] = length
            obs = np.full((length + 1, obs_dim), ep_id, np.float64) + np.arange(length + 1)[:, None] / 10
            if nan_in == ep_id:
                obs[1, 0] = np.nan
            term, trunc = np.zeros(length, bool), np.zeros(length, bool)
            term[-1], trunc[-1] = flag == "term", flag == "trunc"
            data = {
                "observations": obs,
                "actions": np.full((length, ACT), ep_id, np.float32),
                "rewards": np.arange(length, dtype=np.float64) + ep_id,
                "terminations": term,
                "truncations": trunc,
            }
            for key, value in data.items():
                if (ep_id, key) != drop:
                    g.create_dataset(key, data=value)
            g.create_dataset("infos/qpos", data=np.full((length + 1, 2), ep_id, np.float64))
            g.create_dataset("infos/step_cost", data=np.ones(length))


def test_load_minari_flattens_in_numeric_order(tmp_path):
    _write_minari(tmp_path)
    d = load_minari(tmp_path, obs_dim=OBS, action_dim=ACT)
    assert len(d) == 9 and d.num_episodes == 3
    np.testing.assert_array_equal(d.actions[:, 0], [0, 0, 0, 1, 1, 10, 10, 10, 10])  # 0, 1, then 10
    np.testing.assert_array_equal(d.episode_lengths, [3, 2, 4])
    np.testing.assert_array_equal(d.terminals, [0, 0, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(d.timeouts, [0, 0, 0, 0, 1, 0, 0, 0, 1])  # unflagged end -> timeout
    np.testing.assert_array_equal(d.metadata["minari/unflagged_end_episode_ids"], [10])
    np.testing.assert_array_equal(d.metadata["minari/episode_ids"], [0, 1, 10])
    assert d.metadata["minari/dataset_id"] == "toy/hopper-v0"
    # next_observations are the episode's own next rows, never the next episode's first.
    np.testing.assert_allclose(d.next_observations[2], [0.3] * OBS)
    np.testing.assert_allclose(d.observations[3], [1.0] * OBS)
    np.testing.assert_allclose(d.next_observations[:, 0] - d.observations[:, 0], 0.1, atol=1e-6)
    assert d.infos["qpos"].shape == (9, 2) and d.infos["next_qpos"].shape == (9, 2)
    assert d.infos["step_cost"].shape == (9,)


def test_load_minari_accepts_the_file_itself(tmp_path):
    _write_minari(tmp_path)
    d = load_minari(tmp_path / "data" / "main_data.hdf5")
    assert len(d) == 9


@pytest.mark.parametrize(
    "kwargs, load_kw, match",
    [
        ({"drop": (1, "truncations")}, {}, r"\[episode_1\]: missing required key 'truncations'"),
        ({"drop": (10, "observations")}, {}, r"\[episode_10\]: missing required key 'observations'"),
        ({"nan_in": 1}, {}, r"\[episode_1\]: 'observations' holds NaN or inf; first bad step 1"),
        ({}, {"obs_dim": 11}, "observations have size 3, expected 11"),
    ],
)
def test_load_minari_broken(tmp_path, kwargs, load_kw, match):
    _write_minari(tmp_path, **kwargs)
    with pytest.raises(DatasetError, match=match) as info:
        load_minari(tmp_path, **load_kw)
    assert "main_data.hdf5" in str(info.value)


def test_load_minari_length_mismatch(tmp_path):
    _write_minari(tmp_path)
    with h5py.File(tmp_path / "data" / "main_data.hdf5", "a") as f:
        del f["episode_1/rewards"]
        f["episode_1/rewards"] = np.zeros(5)
    with pytest.raises(DatasetError, match=r"main_data.hdf5 \[episode_1\]: 'rewards' has shape \(5,\), expected \(2,\)"):
        load_minari(tmp_path)
