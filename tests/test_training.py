"""Training on the CPU with tiny configs: loss goes down, checkpoints round-trip, resume is exact."""

import dataclasses
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.data import Dataset, Transitions, save_d4rl
from jaxplan.training import (
    Checkpointer,
    CheckpointMismatchError,
    DiffuserTrainConfig,
    dataset_loss,
    EnsembleTrainConfig,
    ema_update,
    export_diffuser,
    export_ensemble,
    init_diffuser_state,
    load_diffuser,
    load_ensemble,
    load_env_dataset,
    mixed_precision,
    read_log,
    train_diffuser,
    train_ensemble,
)
from jaxplan.nets import ensemble_loss
from jaxplan.training.loop import read_meta

OBS, ACT = 11, 3  # hopper

TINY_DD = DiffuserTrainConfig(
    env="hopper",
    horizon=8,
    diffusion_steps=5,
    dim=8,
    dim_mults=(1, 2),
    batch_size=8,
    grad_accum=2,
    learning_rate=1e-3,
    ema_start=4,
    ema_every=2,
    steps=8,
    steps_per_call=4,
    checkpoint_every=4,
)
TINY_ENS = EnsembleTrainConfig(
    env="hopper",
    members=2,
    hidden=(16, 16),
    learning_rate=3e-3,
    batch_size=32,
    ema_start=4,
    ema_every=2,
    steps=8,
    steps_per_call=4,
    checkpoint_every=4,
)


def toy_dataset(num_episodes: int = 4, length: int = 24, obs_dim: int = OBS, act_dim: int = ACT, seed: int = 0) -> Dataset:
    """Episodes of s_{t+1} = s_t + 0.1 B a_t + small noise (learnable inverse dynamics), half terminated."""
    rng = np.random.default_rng(seed)
    mix = rng.normal(size=(act_dim, obs_dim))
    obs, acts = [], []
    for _ in range(num_episodes):
        s = rng.normal(size=obs_dim) * 0.1
        a = np.tanh(rng.normal(size=(length, act_dim)))
        for t in range(length):
            obs.append(s)
            s = s + 0.1 * a[t] @ mix + 0.005 * rng.normal(size=obs_dim)
        acts.append(a)
    n = num_episodes * length
    ends = np.arange(1, num_episodes + 1) * length - 1
    terminals, timeouts = np.zeros(n, bool), np.zeros(n, bool)
    terminals[ends[1::2]] = True
    timeouts[ends[0::2]] = True
    return Dataset(
        observations=np.asarray(obs, np.float32),
        actions=np.concatenate(acts).astype(np.float32),
        rewards=rng.uniform(0.5, 1.5, size=n).astype(np.float32),
        terminals=terminals,
        timeouts=timeouts,
    )


def leaves_equal(a, b) -> bool:
    """Bit-exact equality of two pytrees (structure, dtypes, values)."""
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    if jax.tree.structure(a) != jax.tree.structure(b) or len(la) != len(lb):
        return False
    return all(np.asarray(x).dtype == np.asarray(y).dtype and np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


@pytest.fixture(scope="module")
def dataset():
    return toy_dataset()


@pytest.fixture(scope="module")
def dd_run(dataset, tmp_path_factory):
    """An uninterrupted 8-step tiny diffuser run: (workdir, final state)."""
    workdir = str(tmp_path_factory.mktemp("dd"))
    return workdir, train_diffuser(TINY_DD, dataset, workdir, progress=False)


@pytest.fixture(scope="module")
def ens_run(dataset, tmp_path_factory):
    """An uninterrupted 8-step tiny NLL ensemble run: (workdir, final state)."""
    workdir = str(tmp_path_factory.mktemp("ens"))
    return workdir, train_ensemble(TINY_ENS.replace(head="nll"), dataset, workdir, progress=False)


# ---------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    "cls, changes, match",
    [
        (DiffuserTrainConfig, dict(horizon=1), "horizon must be >= 2"),
        (DiffuserTrainConfig, dict(steps=0), "steps must be >= 1"),
        (DiffuserTrainConfig, dict(env="cheetah"), "env must be one of"),
        (DiffuserTrainConfig, dict(normalizer="quantile"), "normalizer must be one of"),
        (DiffuserTrainConfig, dict(compute_dtype="float16"), "compute_dtype must be one of"),
        (DiffuserTrainConfig, dict(horizon=10, dim_mults=(1, 2, 4)), "multiple of"),
        (EnsembleTrainConfig, dict(members=0), "members must be >= 1"),
        (EnsembleTrainConfig, dict(steps=0), "steps must be >= 1"),
        (EnsembleTrainConfig, dict(head="laplace"), "head must be one of"),
        (EnsembleTrainConfig, dict(env="ant"), "env must be one of"),
        (EnsembleTrainConfig, dict(holdout_fraction=1.0), "holdout_fraction must be in"),
        (EnsembleTrainConfig, dict(patience=3), "patience needs holdout_fraction > 0"),
        (EnsembleTrainConfig, dict(holdout_fraction=0.1, holdout_every=0), "holdout_every must be >= 1"),
    ],
)
def test_bad_config_is_a_clear_error(cls, changes, match):
    with pytest.raises(ValueError, match=match):
        cls(**changes)


def test_defaults_are_the_papers():
    c = DiffuserTrainConfig()
    assert (c.horizon, c.diffusion_steps, c.dim, c.dim_mults) == (100, 100, 128, (1, 4, 8))
    assert (c.learning_rate, c.batch_size, c.grad_accum, c.effective_batch) == (2e-4, 32, 2, 64)
    assert (c.ema_decay, c.ema_every, c.ema_start, c.returns_scale) == (0.995, 10, 2000, 400.0)
    assert DiffuserTrainConfig(env="walker2d").returns_scale == 550.0
    e = EnsembleTrainConfig()
    assert (e.members, e.hidden, e.head) == (5, (512, 512), "mse")


def test_dataset_of_another_env_is_an_error(dataset, tmp_path):
    bad = toy_dataset(obs_dim=17, act_dim=6)
    with pytest.raises(ValueError, match="another environment"):
        train_diffuser(TINY_DD, bad, str(tmp_path / "a"), progress=False)
    with pytest.raises(ValueError, match="another environment"):
        train_ensemble(TINY_ENS, bad, str(tmp_path / "b"), progress=False)
    path = str(tmp_path / "walker.hdf5")
    save_d4rl(bad, path)
    with pytest.raises(ValueError, match="another environment"):
        load_env_dataset(path, "hopper")
    assert load_env_dataset(path, "walker2d").obs_dim == 17


# ---------------------------------------------------------------- EMA


def test_ema_follows_the_schedule():
    decay, every, start = 0.9, 3, 7
    update = jax.jit(lambda e, p, s: ema_update(e, p, s, decay, every, start))
    ema = {"w": jnp.zeros(())}
    expect = 0.0
    for step in range(20):
        params = {"w": jnp.asarray(float(step + 1))}
        ema = update(ema, params, jnp.asarray(step, jnp.int32))
        if step % every == 0:
            # Before `start` the EMA is reset to the params (the Diffuser trainer); then it decays.
            expect = float(step + 1) if step < start else decay * expect + (1 - decay) * (step + 1)
        np.testing.assert_allclose(float(ema["w"]), expect, rtol=1e-6)


# ---------------------------------------------------------------- diffuser


def test_diffuser_loss_decreases(dataset, tmp_path):
    config = TINY_DD.replace(steps=240, checkpoint_every=240)
    state = train_diffuser(config, dataset, str(tmp_path), progress=False)
    log = read_log(str(tmp_path))
    assert [r["step"] for r in log] == list(range(4, 241, 4))
    first = np.mean([r["loss"] for r in log[:5]])
    last = np.mean([r["loss"] for r in log[-5:]])
    assert last < 0.8 * first, (first, last)
    # dataset_loss measures what training lowered, reproducibly
    _, _, normalizer = load_diffuser(str(tmp_path))
    params = state.params  # (the EMA's 0.995 lags far behind over 240 steps)
    untrained = init_diffuser_state(config).params
    seen, seen_se = dataset_loss(config, params, normalizer, dataset, batches=4, batch_size=64)
    fresh, _ = dataset_loss(config, untrained, normalizer, dataset, batches=4, batch_size=64)
    assert seen < 0.8 * fresh, (seen, fresh)
    assert 0 < seen_se < seen
    assert dataset_loss(config, params, normalizer, dataset, batches=4, batch_size=64) == (seen, seen_se)
    with pytest.raises(ValueError, match="batches must be >= 2"):
        dataset_loss(config, params, normalizer, dataset, batches=1)


def test_diffuser_checkpoint_round_trip_is_bit_exact(dd_run, tmp_path):
    workdir, state = dd_run
    ckpt = Checkpointer(workdir, create=False)
    assert ckpt.latest_step() == 8
    restored = ckpt.restore_state(jax.eval_shape(lambda: init_diffuser_state(TINY_DD)))
    ckpt.close()
    assert leaves_equal(restored, state)
    config, params, normalizer = load_diffuser(workdir)
    assert config == TINY_DD
    assert leaves_equal(params, state.ema_params)
    assert not leaves_equal(state.ema_params, state.params)  # the EMA is active past ema_start
    path = str(tmp_path / "dd.msgpack")
    with open(path, "wb") as f:
        f.write(b"a truncated earlier export")  # replaced whole
    assert export_diffuser(workdir, path) == os.path.getsize(path)
    assert not os.path.exists(path + ".partial")  # written aside, then renamed into place
    config2, params2, normalizer2 = load_diffuser(path)
    assert config2 == TINY_DD and leaves_equal(params2, params)
    assert leaves_equal(dataclasses.asdict(normalizer2), dataclasses.asdict(normalizer))


def test_bfloat16_export_halves_the_file_and_loads_as_float32(dd_run, tmp_path):
    workdir, _ = dd_run
    full, half = str(tmp_path / "f32.msgpack"), str(tmp_path / "bf16.msgpack")
    export_diffuser(workdir, full)
    assert export_diffuser(workdir, half, param_dtype="bfloat16") == os.path.getsize(half)
    config, params, _ = load_diffuser(full)
    param_bytes = sum(x.nbytes for x in jax.tree.leaves(params))  # float32; the normalizer and meta stay as they were
    assert os.path.getsize(full) - os.path.getsize(half) >= 0.45 * param_bytes
    config2, rounded, _ = load_diffuser(half)
    assert config2 == config
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(rounded)):
        assert b.dtype == jnp.float32 and b.shape == a.shape
        assert jnp.allclose(a, b, rtol=2.0 ** -8, atol=0.0)  # bfloat16 keeps 8 significant bits
    assert not leaves_equal(params, rounded)  # they were rounded, not kept
    with pytest.raises(ValueError, match="param_dtype"):
        export_diffuser(workdir, str(tmp_path / "x.msgpack"), param_dtype="float16")


def test_diffuser_resume_equals_uninterrupted(dd_run, dataset, tmp_path):
    _, uninterrupted = dd_run
    workdir = str(tmp_path)
    half = train_diffuser(TINY_DD.replace(steps=4), dataset, workdir, progress=False)
    assert int(half.step) == 4
    resumed = train_diffuser(TINY_DD, dataset, workdir, progress=False)
    assert int(resumed.step) == 8
    assert leaves_equal(resumed, uninterrupted)
    assert [r["step"] for r in read_log(workdir)] == [4, 8]


def test_time_budget_stops_with_a_checkpoint(dd_run, dataset, tmp_path):
    state = train_diffuser(TINY_DD.replace(steps=400, max_seconds=0.0), dataset, str(tmp_path), progress=False)
    assert int(state.step) == 4
    ckpt = Checkpointer(str(tmp_path), create=False)
    assert ckpt.latest_step() == 4
    ckpt.close()


def test_same_seed_same_result_other_seed_differs(dd_run, dataset, tmp_path):
    _, first = dd_run
    again = train_diffuser(TINY_DD, dataset, str(tmp_path / "a"), progress=False)
    assert leaves_equal(again, first)
    other = train_diffuser(TINY_DD.replace(seed=1), dataset, str(tmp_path / "b"), progress=False)
    assert not leaves_equal(other.params, first.params)


def test_checkpoint_of_another_config_is_an_error(dd_run, dataset):
    workdir, _ = dd_run
    with pytest.raises(CheckpointMismatchError, match="dim: checkpoint 8 vs config 16"):
        train_diffuser(TINY_DD.replace(dim=16), dataset, workdir, progress=False)
    with pytest.raises(CheckpointMismatchError, match="another dataset"):
        train_diffuser(TINY_DD, toy_dataset(seed=5), workdir, progress=False)
    with pytest.raises(CheckpointMismatchError, match="not a 'ensemble'"):
        train_ensemble(TINY_ENS, dataset, workdir, progress=False)
    with pytest.raises(CheckpointMismatchError, match="not a 'ensemble'"):
        load_ensemble(workdir)
    with pytest.raises(FileNotFoundError, match="no such file or directory"):  # a mistyped path, not "no checkpoints"
        load_diffuser(str(workdir) + ".msgpack")
    # Loop-only fields may change: asking for no more steps than done is a no-op resume.
    assert int(train_diffuser(TINY_DD.replace(steps_per_call=2), dataset, workdir, progress=False).step) == 8


def test_warm_start_from_an_export(dd_run, ens_run, dataset, tmp_path):
    workdir, state = dd_run
    path = str(tmp_path / "dd.msgpack")
    export_diffuser(workdir, path)
    _, exported, normalizer = load_diffuser(path)
    # A tiny learning rate: 4 Adam steps move each weight by ~4e-9, so the run must start at the export.
    warm_dir = str(tmp_path / "warm")
    warm = train_diffuser(TINY_DD.replace(steps=4, learning_rate=1e-9, batch_size=4), dataset, warm_dir,
                          progress=False, init_from=path)
    assert int(warm.step) == 4
    gap = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree.leaves(warm.params), jax.tree.leaves(exported)))
    fresh_gap = max(float(jnp.max(jnp.abs(a - b))) for a, b in
                    zip(jax.tree.leaves(init_diffuser_state(TINY_DD).params), jax.tree.leaves(exported)))
    assert gap < 1e-7 < 1e-3 < fresh_gap, (gap, fresh_gap)
    _, _, warm_norm = load_diffuser(warm_dir)
    assert leaves_equal(dataclasses.asdict(warm_norm), dataclasses.asdict(normalizer))  # the export's, not a refit
    assert read_meta(warm_dir)["init_from"]["file"] == "dd.msgpack"
    # Only optimiser and loop fields may differ; the network, data and kind must match.
    with pytest.raises(ValueError, match="dim: export 8 vs config 16"):
        train_diffuser(TINY_DD.replace(dim=16), dataset, str(tmp_path / "b"), progress=False, init_from=path)
    with pytest.raises(ValueError, match="horizon: export 8 vs config 16"):
        train_diffuser(TINY_DD.replace(horizon=16), dataset, str(tmp_path / "c"), progress=False, init_from=path)
    ens_path = str(tmp_path / "ens.msgpack")
    export_ensemble(ens_run[0], ens_path)
    with pytest.raises(ValueError, match="holds a 'ensemble' model; this run trains a 'diffuser' one"):
        train_diffuser(TINY_DD, dataset, str(tmp_path / "e"), progress=False, init_from=ens_path)
    with pytest.raises(FileNotFoundError, match="no such exported file"):
        train_diffuser(TINY_DD, dataset, str(tmp_path / "d"), progress=False, init_from=path + ".missing")
    # A workdir with a checkpoint resumes; init_from is then ignored.
    assert int(train_diffuser(TINY_DD.replace(steps=4, learning_rate=1e-9, batch_size=4), dataset, warm_dir,
                              progress=False, init_from=path + ".missing").step) == 4


# ---------------------------------------------------------------- ensemble


@pytest.mark.parametrize("head", ["mse", "nll"])
def test_ensemble_loss_decreases_and_members_differ(head, dataset, tmp_path):
    config = TINY_ENS.replace(head=head, steps=200, steps_per_call=50, checkpoint_every=200)
    state = train_ensemble(config, dataset, str(tmp_path), progress=False)
    log = read_log(str(tmp_path))
    assert log[-1]["loss"] < log[0]["loss"] - (0.05 if head == "mse" else 0.3), log
    kernels = jax.tree.leaves(state.params)
    assert all(k.shape[0] == 2 for k in kernels)
    assert not np.array_equal(np.asarray(kernels[-1][0]), np.asarray(kernels[-1][1]))


def test_ensemble_round_trip_and_resume(ens_run, dataset, tmp_path):
    workdir, uninterrupted = ens_run
    config, params, normalizer = load_ensemble(workdir)
    assert config == TINY_ENS.replace(head="nll")
    assert leaves_equal(params, uninterrupted.ema_params)
    path = str(tmp_path / "ens.msgpack")
    export_ensemble(workdir, path)
    assert leaves_equal(load_ensemble(path)[1], params)
    resume_dir = str(tmp_path / "resume")
    train_ensemble(config.replace(steps=4), dataset, resume_dir, progress=False)
    resumed = train_ensemble(config, dataset, resume_dir, progress=False)
    assert leaves_equal(resumed, uninterrupted)
    with pytest.raises(CheckpointMismatchError, match="head: checkpoint 'nll' vs config 'mse'"):
        train_ensemble(config.replace(head="mse"), dataset, workdir, progress=False)


HOLD = TINY_ENS.replace(head="mse", ema_decay=0.8, holdout_fraction=0.25, holdout_every=10, steps=120, steps_per_call=50,
                        checkpoint_every=120)


@pytest.fixture(scope="module")
def holdout_run(tmp_path_factory):
    """A tiny MSE ensemble with two of eight episodes held out, checked every 10 steps: (workdir, data, state)."""
    workdir = str(tmp_path_factory.mktemp("hold"))
    data = toy_dataset(num_episodes=8)
    return workdir, data, train_ensemble(HOLD, data, workdir, progress=False)


def test_holdout_checks_log_the_error_and_keep_the_best(holdout_run, tmp_path):
    from jaxplan.data import fit_normalizer, split_episodes
    from jaxplan.training import read_best
    from jaxplan.training.ensemble import ensemble_transitions, holdout_error_fn

    workdir, data, state = holdout_run
    checks = [r for r in read_log(workdir) if "holdout_error" in r]
    assert [r["step"] for r in checks] == list(range(10, 121, 10))
    errors = [r["holdout_error"] for r in checks]
    assert min(errors) < 0.8 * errors[0], errors  # training lowers the error on episodes it never saw
    # ... and more on the episodes it trains on: the gap opens as it fits its own data.
    gaps = [r["holdout_error"] - r["train_error"] for r in checks]
    assert gaps[-1] > gaps[0] and gaps[-1] > 0, gaps
    best = read_best(workdir)
    assert best["holdout_error"] == min(errors) and best["step"] == checks[int(np.argmin(errors))]["step"]
    assert best["held_out_transitions"] == 2 * (24 - 1)
    # The kept model is the best check's: its error, measured afresh on the same held-out episodes, is the logged one.
    _, held = split_episodes(data, HOLD.holdout_fraction, HOLD.seed)
    config, params, normalizer = load_ensemble(os.path.join(workdir, "best.msgpack"))
    assert config == HOLD
    error = float(holdout_error_fn(config, ensemble_transitions(config, held, normalizer))(params))
    assert error == pytest.approx(best["holdout_error"], rel=1e-5)
    # ... and the normalizer was fitted without the held-out episodes.
    kept, _ = split_episodes(data, HOLD.holdout_fraction, HOLD.seed)
    refit = fit_normalizer(HOLD.normalizer, kept.observations)
    assert leaves_equal(jax.tree.leaves(refit), jax.tree.leaves(normalizer))
    path = str(tmp_path / "export.msgpack")
    export_ensemble(workdir, path)  # without a step: the best check's model
    assert read_meta_of_export(path)["step"] == best["step"]
    assert leaves_equal(load_ensemble(path)[1], params)
    if best["step"] != 120:
        assert not leaves_equal(load_ensemble(workdir)[1], params)  # the newest checkpoint is another model


def read_meta_of_export(path):
    from jaxplan.training import read_export

    return read_export(path)[0]


def test_early_stopping_stops_after_patience_and_stays_stopped(tmp_path):
    # A learning rate too small to change the error: no check after the first improves by min_delta.
    config = HOLD.replace(learning_rate=1e-9, patience=2, min_delta=1e-3)
    data = toy_dataset(num_episodes=8)
    state = train_ensemble(config, data, str(tmp_path), progress=False)
    assert int(state.step) == 40  # the check at 10 is the best; 20, 30 and 40 do not improve; patience 2 is exceeded
    log = read_log(str(tmp_path))
    assert log[-1]["step"] == 40 and log[-1]["best_step"] == 10
    assert Checkpointer(str(tmp_path), create=False).latest_step() == 40
    again = train_ensemble(config, data, str(tmp_path), progress=False)  # a resumed run is still stopped
    assert int(again.step) == 40 and len(read_log(str(tmp_path))) == len(log)
    with pytest.raises(CheckpointMismatchError, match="holdout_fraction"):
        train_ensemble(config.replace(holdout_fraction=0.5), data, str(tmp_path), progress=False)


def test_a_resume_from_before_the_last_checks_counts_each_check_once(tmp_path):
    from jaxplan.data import fit_normalizer
    from jaxplan.training import HoldoutMonitor

    errors = iter([1.0, 0.5, 0.6, 0.7, 0.6, 0.7, 0.8])  # the checks at 10..40, then 30..50 redone after the resume
    normalizer = fit_normalizer("gaussian", np.random.default_rng(0).normal(size=(16, 3)))
    params = {"w": np.zeros(2, np.float32)}

    def monitor():
        return HoldoutMonitor(lambda p: next(errors), str(tmp_path), every=10, patience=2)

    first = monitor()
    for step in (10, 20, 30, 40):
        first.check(step, params, normalizer, {"step": step})
    assert first.best_step == 20 and int(first.stopper.patience_count) == 2 and not first.should_stop
    again = monitor().resume(20)  # the checkpoint is at 20: the checks at 30 and 40 are redone, not counted twice
    assert again.best_step == 20 and int(again.stopper.patience_count) == 0 and again.history == [[10, 1.0], [20, 0.5]]
    for step in (30, 40):
        again.check(step, params, normalizer, {"step": step})
        assert not again.should_stop
    again.check(50, params, normalizer, {"step": 50})
    assert again.should_stop and again.best_step == 20  # the third check without improvement exceeds patience 2
    assert [s for s, _ in monitor().resume().history] == [10, 20, 30, 40, 50]


def test_holdout_pairs_are_what_the_checks_measure(tmp_path):
    from jaxplan.training.ensemble import holdout_error_fn

    data, other = toy_dataset(num_episodes=8), toy_dataset(num_episodes=2, seed=1)
    pairs = str(tmp_path / "pairs.npz")
    np.savez(pairs, observations=other.observations[:-1], next_observations=other.observations[1:] + 0.01,
             actions=other.actions[:-1])
    config = HOLD.replace(holdout_pairs=pairs, steps=30)
    train_ensemble(config, data, str(tmp_path / "run"), progress=False)
    log = [r for r in read_log(str(tmp_path / "run")) if "holdout_error" in r]
    assert [r["step"] for r in log] == [10, 20, 30]
    assert all("episodes_holdout_error" in r and "train_error" in r for r in log)  # the held-out episodes, beside
    cfg, params, normalizer = load_ensemble(str(tmp_path / "run" / "best.msgpack"))
    best = min(log, key=lambda r: r["holdout_error"])
    with np.load(pairs) as f:
        t = Transitions(normalizer.normalize(f["observations"]), normalizer.normalize(f["next_observations"]),
                        jnp.asarray(f["actions"]))
    assert float(holdout_error_fn(cfg, t)(params)) == pytest.approx(best["holdout_error"], rel=1e-5)
    assert best["holdout_error"] != pytest.approx(best["episodes_holdout_error"], rel=1e-3)
    np.savez(str(tmp_path / "bad.npz"), observations=other.observations, actions=other.actions)
    with pytest.raises(ValueError, match="need arrays \\['next_observations'\\]"):
        train_ensemble(config.replace(holdout_pairs=str(tmp_path / "bad.npz")), data, str(tmp_path / "r2"), progress=False)
    np.savez(str(tmp_path / "bad.npz"), observations=other.observations, next_observations=other.observations,
             actions=other.observations)
    with pytest.raises(ValueError, match="this ensemble needs"):
        train_ensemble(config.replace(holdout_pairs=str(tmp_path / "bad.npz")), data, str(tmp_path / "r3"), progress=False)


def test_checkpoint_from_before_the_holdout_fields_still_resumes():
    from jaxplan.training.checkpoint import check_compatible
    from jaxplan.training.config import config_to_dict

    current = {"format_version": 1, "kind": "ensemble", "config": config_to_dict(TINY_ENS), "dataset_fingerprint": "x"}
    old = {**current, "config": {k: v for k, v in current["config"].items() if k not in ("holdout_fraction", "min_delta")}}
    check_compatible(old, current, "here", config_to_dict(EnsembleTrainConfig()))
    with pytest.raises(CheckpointMismatchError, match="holdout_fraction"):
        check_compatible(old, {**current, "config": config_to_dict(TINY_ENS.replace(holdout_fraction=0.1))}, "here",
                         config_to_dict(EnsembleTrainConfig()))


def test_bfloat16_mixed_precision_changes_only_the_matmuls(ens_run, dataset):
    _, state = ens_run
    cfg = TINY_ENS.replace(head="nll").ensemble_config
    s = jnp.asarray(dataset.observations[:-1])
    s_next = jnp.asarray(dataset.observations[1:])
    a = jnp.asarray(dataset.actions[:-1])
    loss = lambda p: ensemble_loss(cfg, p, s, s_next, a)  # noqa: E731
    f32 = jax.jit(loss)(state.params)
    bf16_loss = jax.jit(mixed_precision(loss, "bfloat16"))
    bf16 = bf16_loss(state.params)
    grads = jax.jit(jax.grad(mixed_precision(loss, "bfloat16")))(state.params)
    assert bf16.dtype == jnp.float32 and float(bf16) != float(f32)
    np.testing.assert_allclose(float(bf16), float(f32), rtol=0.05, atol=0.02)
    assert all(g.dtype == jnp.float32 for g in jax.tree.leaves(grads))


def test_ensemble_quality_script_reports_the_error_it_measures(ens_run, dataset, tmp_path):
    """experiments/ensemble_quality.py on a gzip file without next_observations: its error is predict's."""
    import json

    from jaxplan.data import load_d4rl
    from jaxplan.nets import predict
    import ensemble_quality
    path = tmp_path / "toy.hdf5"
    save_d4rl(dataclasses.replace(dataset, next_observations=None), path, compression="gzip")
    out = tmp_path / "q"
    argv = ["--dataset", str(path), "--ensemble", ens_run[0], "--transitions", "30", "--noise", "0.5", "--out", str(out)]
    assert ensemble_quality.main(argv) == 0
    row = json.loads((out / "ensemble_quality.json").read_text())["rows"][0]
    assert row["head"] == "nll" and row["members"] == 2
    q = [row["u_quantiles"][k] for k in ("0.1", "0.5", "0.9", "0.99")]
    assert 0 < q[0] <= q[1] <= q[2] <= q[3]
    s, s_next, a = ensemble_quality.sample_pairs(load_d4rl(path), 30, 0)
    ends = set((dataset.episode_ends - 1).tolist())  # no pair crosses an episode boundary
    idx = [int(np.flatnonzero((dataset.observations == x).all(axis=1))[0]) for x in s]
    assert not ends & set(idx) and np.array_equal(s_next, dataset.observations[np.array(idx) + 1])
    config, params, normalizer = load_ensemble(ens_run[0])
    a_hat, _ = predict(config.ensemble_config, params, normalizer.normalize(s), normalizer.normalize(s_next))
    assert row["action_error_mean"] == pytest.approx(float(np.abs(np.asarray(a_hat) - a).mean()), rel=1e-5)
    members = row["member_action_errors"]  # each member alone: the mean's error is at most their mean (convexity)
    assert len(members) == 2 and len(set(members)) == 2 and row["action_error_mean"] <= np.mean(members) + 1e-6
    assert (out / "ensemble_quality.png").stat().st_size > 0
    with pytest.raises(SystemExit, match=f"obs {OBS} / action {ACT}"):
        bad = tmp_path / "bad.hdf5"
        save_d4rl(toy_dataset(obs_dim=OBS + 1), bad)
        ensemble_quality.main(["--dataset", str(bad), "--ensemble", ens_run[0], "--out", str(out)])


def test_plan_quality_start_rows_are_episode_starts(dataset):
    """plan_quality.py --from-starts plans from episodes' first rows only, never a one-step episode's."""
    import plan_quality
    terminals = np.zeros(len(dataset), bool)
    terminals[[0, 5, 6, 20]] = True  # episodes 0-0 (one step), 1-5, 6-6 (one step), 7-20, 21-end
    d = dataclasses.replace(dataset, terminals=terminals, timeouts=np.zeros(len(dataset), bool))
    assert plan_quality.start_rows(d, 100, 0).tolist() == [1, 7, 21]  # all of them, sorted
    two = plan_quality.start_rows(d, 2, 3)
    assert len(two) == 2 and set(two.tolist()) <= {1, 7, 21} and two[0] < two[1]
    with pytest.raises(SystemExit, match="two steps"):
        plan_quality.start_rows(dataclasses.replace(d, terminals=np.ones(len(dataset), bool)), 4, 0)


def test_diffuser_fit_script_reports_dataset_loss_per_file(dd_run, dataset, tmp_path):
    """experiments/diffuser_fit.py: each file's loss is dataset_loss's under the model's normaliser, and the ratio theirs."""
    import json

    import diffuser_fit
    train, held = tmp_path / "train.hdf5", tmp_path / "held.hdf5"
    save_d4rl(dataset, train)
    save_d4rl(toy_dataset(seed=1), held)
    out = tmp_path / "fit"
    argv = ["--env", "hopper", "--diffuser", dd_run[0], "--dataset", str(train), "--held-out", str(held),
            "--batches", "3", "--batch-size", "16", "--out", str(out)]
    assert diffuser_fit.main(argv) == 0
    row = json.loads((out / "diffuser_fit.json").read_text())["rows"][0]
    config, params, normalizer = load_diffuser(dd_run[0])
    for f, d in ((str(train), dataset), (str(held), toy_dataset(seed=1))):
        assert (row["losses"][f]["mean"], row["losses"][f]["se"]) == dataset_loss(config, params, normalizer, d, 3, 16)
    assert row["held_out_over_training"] == [row["losses"][str(held)]["mean"] / row["losses"][str(train)]["mean"]]
    assert (out / "diffuser_fit.png").stat().st_size > 0
    assert row["label"] == os.path.basename(dd_run[0])
    with pytest.raises(SystemExit):
        diffuser_fit.main(argv[:-4] + ["--batches", "1", "--out", str(out)])
    with pytest.raises(SystemExit):  # a label per diffuser
        diffuser_fit.main(argv + ["--labels", "a", "b"])
    with pytest.raises(ValueError, match="another environment"):  # hopper files for a walker2d run
        diffuser_fit.main(["--env", "walker2d"] + argv[2:])


def test_plan_quality_script_measures_the_plans_first_step(dd_run, ens_run, dataset, tmp_path):
    """experiments/plan_quality.py on tiny models: plans start at s_t, and its action error is predict's on plan[1]."""
    import json

    from jaxplan.data import load_d4rl
    from jaxplan.nets import predict
    from jaxplan.planners.build import load_models
    import ensemble_quality
    import plan_quality
    path = tmp_path / "toy.hdf5"
    # MuJoCo states whose hopper observations are the toy ones (obs = qpos[1:], qvel), for the replay check
    qpos = np.concatenate([np.zeros((len(dataset), 1)), dataset.observations[:, :5]], axis=1)
    save_d4rl(dataclasses.replace(dataset, infos={"qpos": qpos, "qvel": dataset.observations[:, 5:]}), path)
    out = tmp_path / "pq"
    argv = ["--env", "hopper", "--dataset", str(path), "--diffuser", dd_run[0], "--ensemble", ens_run[0],
            "--transitions", "6", "--out", str(out)]
    assert plan_quality.main(argv + ["--save-pairs", str(tmp_path / "pairs.npz")]) == 0
    row = json.loads((out / "plan_quality.json").read_text())["rows"][0]
    assert row["first_state_max_abs_diff"] < 1e-4  # the plan is conditioned on s_t
    # the replay starts from the sampled rows' own states (a row mix-up would start elsewhere)
    assert row["replay_start_max_abs_diff"] < 1e-5
    assert row["feasibility_error_std"] == pytest.approx(float(np.mean(row["feasibility_error_std_per_dim"])), rel=1e-5)
    assert row["feasibility_error_std"] > 0 and row["plan_action_outcome_error_std"] > 0
    assert row["replay_data_action_error_std"] > 0.01  # the toy data's steps are not MuJoCo's
    assert len(row["plan_step_std_per_position"]) == 7  # H 8
    # jitter: the plans' and the data's, per dimension, and split into hopper's 5 position and 6 velocity dims
    assert len(row["plan_jitter_per_dim"]) == len(row["data_jitter_per_dim"]) == OBS
    assert row["plan_jitter_positions"] == pytest.approx(float(np.mean(row["plan_jitter_per_dim"][:5])), rel=1e-5)
    assert row["data_jitter_velocities"] == pytest.approx(float(np.mean(row["data_jitter_per_dim"][5:])), rel=1e-5)
    noise = np.random.default_rng(0).normal(size=(64, 50, 2))
    smooth = np.cumsum(np.cumsum(noise, axis=1), axis=1)  # integrated twice: steps dominate second differences
    assert 1.6 < plan_quality.jitter(noise).mean() < 1.9 and plan_quality.jitter(smooth).mean() < 0.5
    assert row["plan_step_std"] == pytest.approx(float(np.mean(row["plan_step_std_per_position"])), rel=1e-5)
    s, s_next, a = ensemble_quality.sample_pairs(load_d4rl(path), 6, 0)
    std = np.maximum(np.concatenate([s, s_next]).std(axis=0), 1e-6)
    assert row["data_step_std"] == pytest.approx(float((np.abs(s_next - s) / std).mean()), rel=1e-5)
    assert len(row["next_state_error_std_per_dim"]) == OBS and row["next_state_error_std"] > 0
    models = load_models(dd_run[0], ens_run[0])
    en, ecfg = models.params.ensemble_normalizer, models.ensemble_config.ensemble_config
    a_data, _ = predict(ecfg, models.params.ensemble, en.normalize(s), en.normalize(s_next))
    assert row["action_error_ensemble_on_data"] == pytest.approx(float(np.abs(np.asarray(a_data) - a).mean()), rel=1e-5)
    # --save-pairs: the sampled (s_t, a_t) with the plans' next states, whose action error is the row's
    with np.load(tmp_path / "pairs.npz") as f:
        np.testing.assert_array_equal(f["observations"], s)
        np.testing.assert_array_equal(f["actions"], a)
        plan_next = f["next_observations"]
    assert not np.allclose(plan_next, s_next)
    a_plan, _ = predict(ecfg, models.params.ensemble, en.normalize(s), en.normalize(plan_next))
    assert row["action_error_plan"] == pytest.approx(float(np.abs(np.asarray(a_plan) - a).mean()), rel=1e-5)
    assert 0 < row["u_plan_quantiles"]["0.1"] <= row["u_plan_quantiles"]["0.99"]
    assert (out / "plan_quality.png").stat().st_size > 0
    with pytest.raises(ValueError, match="walker2d"):
        plan_quality.main(argv[:1] + ["walker2d"] + argv[2:])
    # --from-starts: the episodes' first rows, errors in the whole dataset's std
    assert plan_quality.main(argv[:-1] + [str(tmp_path / "pqs"), "--from-starts"]) == 0
    starts = json.loads((tmp_path / "pqs" / "plan_quality.json").read_text())
    toy = load_d4rl(path)
    rows = plan_quality.start_rows(toy, 6, 0)
    assert starts["meta"]["states"] == "episode starts" and starts["meta"]["transitions"] == len(rows) == 4
    s0, s1 = toy.observations[rows], toy.observations[rows + 1]
    want = (np.abs(s1 - s0) / np.maximum(toy.observations.std(axis=0), 1e-6)).mean()
    assert starts["rows"][0]["data_step_std"] == pytest.approx(float(want), rel=1e-5)
    assert starts["rows"][0]["replay_start_max_abs_diff"] < 1e-5
    # experiments/uncertainty_signal.py: the same rows and keys, so the same plans, executed open loop
    import uncertainty_signal
    us_out = tmp_path / "us"
    us_argv = argv[:-1] + [str(us_out), "--steps", "5", "--deltas", "0", "1e9"]
    assert uncertainty_signal.main(us_argv) == 0
    us = json.loads((us_out / "uncertainty_signal.json").read_text())["rows"][0]
    assert us["first_step_miss_std"] == pytest.approx(row["feasibility_error_std"], rel=1e-3)  # step 0 is plan_quality's check
    assert len(us["u_by_step"]) == len(us["miss_by_step"]) == len(us["live_fraction_by_step"]) == 5
    assert us["live_fraction_by_step"][0] == 1.0 and 6 <= us["live_steps"] <= 30
    assert us["fraction_over_delta"] == {"0.0": 1.0, "1000000000.0": 0.0}  # u > 0 always, never above 1e9
    # no step has u <= 0; under 1e9 are all of them, so their mean miss is the per-step means' live-weighted mean
    assert us["miss_at_or_under_delta"]["0.0"] is None
    alive = np.array(us["live_fraction_by_step"]) * 6  # live episodes by step (None: a step with none left)
    per_step = np.array([0.0 if m is None else m for m in us["miss_by_step"]])
    assert all((m is None) == (n == 0) for m, n in zip(us["miss_by_step"], alive))
    assert us["miss_at_or_under_delta"]["1000000000.0"] == pytest.approx(float(np.dot(per_step, alive) / alive.sum()), rel=1e-4)
    assert -1 <= us["rank_correlation_u_miss"] <= 1 and len(us["miss_by_u_fifth"]) == 5
    assert (us_out / "uncertainty_signal.png").stat().st_size > 0
    # --uncertainty std: the reference code's u on the same plans and actions, so the same misses and another u
    own = models.ensemble_config.ensemble_config.uncertainty
    other = {"variance": "std", "std": "variance"}[own]
    assert us["uncertainty"] == own
    assert uncertainty_signal.main(argv[:-1] + [str(tmp_path / "us2")] + us_argv[len(argv):] + ["--uncertainty", other]) == 0
    us2 = json.loads((tmp_path / "us2" / "uncertainty_signal.json").read_text())
    assert us2["rows"][0]["uncertainty"] == us2["meta"]["uncertainty"] == other
    assert us2["rows"][0]["miss_by_step"] == pytest.approx(us["miss_by_step"], rel=1e-6)
    assert us2["rows"][0]["u_by_step"] != pytest.approx(us["u_by_step"], rel=1e-3)
    with pytest.raises(SystemExit):  # not a kind of u
        uncertainty_signal.main(us_argv + ["--uncertainty", "entropy"])
    with pytest.raises(SystemExit):  # the plan has 8 states: at most 7 steps of it
        uncertainty_signal.main(argv[:-1] + [str(us_out), "--steps", "8"])
    assert uncertainty_signal.rank_correlation(np.arange(5.0), np.arange(5.0) ** 3) == pytest.approx(1.0)
    assert np.isnan(uncertainty_signal.rank_correlation(np.ones(4), np.arange(4.0)))


def test_episode_trace_is_the_rollout_s_own_episodes(dd_run, ens_run, tmp_path):
    """experiments/episode_trace.py on tiny models: its stepped rollout is make_rollout's, step for step."""
    import json

    import jaxplan.envs as envs
    import episode_trace
    from jaxplan.planners.build import load_models, planner_from_models
    steps, b, delta = 6, 3, 1e-3
    out = tmp_path / "et"
    assert episode_trace.main(["--env", "hopper", "--diffuser", dd_run[0], "--ensemble", ens_run[0], "--delta", str(delta),
                               "--episodes", str(b), "--steps", str(steps), "--window", "2", "--no-progress",
                               "--out", str(out)]) == 0
    data = json.loads((out / "episode_trace.json").read_text())
    row, tr = data["rows"][0], {k: np.array(v) for k, v in data["per_step"].items()}
    policy, params = planner_from_models(load_models(dd_run[0], ens_run[0]), "ensemble_action", delta=delta)
    ref = envs.make_rollout(envs.make("hopper"), policy, steps)(jax.random.PRNGKey(0), b, params)
    assert row["lengths"] == np.asarray(ref.lengths).tolist()
    np.testing.assert_allclose(row["normalized_returns"], envs.normalized_score("hopper", np.asarray(ref.returns)), rtol=1e-5)
    assert row["replans"] == tr["replanned"].sum(axis=0).tolist() == np.asarray(ref.policy_state.replans).tolist()
    assert tr["replanned"][0].all() and (tr["age"][0] == 0).all()  # the first step plans, and its plan is new
    live = tr["active"]
    for t in range(1, tr["age"].shape[0]):  # a kept plan ages one step a step; a replan resets it to 0
        keep = live[t] & ~tr["replanned"][t]
        np.testing.assert_array_equal(tr["age"][t][keep], tr["age"][t - 1][keep] + 1)
        assert (tr["age"][t][live[t] & tr["replanned"][t]] == 0).all()
    assert (out / "episode_trace.png").stat().st_size > 0
    fake = {"u": np.array([[1.0], [3.0], [2.0], [0.5]]), "replanned": np.array([[1], [0], [1], [0]], bool),
            "age": np.array([[0], [1], [0], [1]]), "lengths": np.array([4]), "terminated": np.array([True])}
    w = episode_trace.windows(fake, delta=0.5, window=2)
    assert w["falls"] == [{"episode": 0, "length": 4, "replans": 1, "max_age": 1, "max_u_over_delta": 4.0}]
    assert w["other_stretches"] == 1 and w["other_mean"] == {"replans": 1.0, "max_age": 1.0, "max_u_over_delta": 6.0}
    with pytest.raises(SystemExit):
        episode_trace.main(["--env", "hopper", "--diffuser", dd_run[0], "--ensemble", ens_run[0], "--delta", "-1"])


def test_evaluate_grid_script_end_to_end(dd_run, ens_run, tmp_path):
    """experiments/evaluate_grid.py on tiny models and MJX hopper: Table I's four rows from one batch, read back by make_table1."""
    import json
    import evaluate_grid
    import make_table1
    out = tmp_path / "grid"
    steps, v, r = 6, 2, 3
    argv = ["--env", "hopper", "--dataset-name", "toy", "--diffuser", dd_run[0], "--ensemble", ens_run[0],
            "--grid", "1e9", "1e-9", "--validation-episodes", str(v), "--episodes", str(r), "--steps", str(steps),
            "--chunk-steps", "6", "--target-saved", "0.5", "--no-progress", "--out", str(out),
            "--chunk-fractions", "0.5", "1"]  # two sampler sizes (10, 20 of 20 episodes): the default's five compile 5 U-Nets
    assert evaluate_grid.main(argv) == 0
    data = json.loads((out / "evaluate.json").read_text())
    rows = {row["method"]: row for row in data["rows"]}
    assert set(rows) == {"dd", "static", "ea_nll", "ea_calibrated"}
    assert [g["delta"] for g in data["grid"]] == [0.0, 1e-9, 1e9, None]  # sorted, DD first and Static (inf) last
    assert all(row["episodes"] == r and row["validation"]["episodes"] == v for row in rows.values())
    # DD plans at every step; a delta no uncertainty reaches plans only when the plan (H 8 > 6 steps) is new
    assert rows["dd"]["saved_nfe"] == 0.0
    assert rows["static"]["saved_nfe"] == pytest.approx(1 - r / rows["static"]["env_steps"])
    g = {gr["delta"]: gr for gr in data["grid"]}
    assert g[1e-9]["reported"]["saved_nfe"] == 0.0
    assert g[1e9]["reported"]["saved_nfe"] == rows["static"]["saved_nfe"]
    # ea_calibrated: the smallest threshold whose validation saved NFE reaches 0.5 (only 1e9's does)
    assert rows["ea_calibrated"]["delta"] == 1e9
    assert rows["ea_nll"]["delta"] in (1e-9, 1e9)
    assert data["meta"]["batch"] == 4 * (v + r) and data["meta"]["args"]["ensemble_nll"] == ens_run[0]
    assert data["meta"]["args"]["chunk_fractions"] == [0.5, 1.0]
    assert (out / "grid.png").stat().st_size > 0
    table = make_table1.rows_from(str(out / "evaluate.json"))
    assert sorted(t["method"] for t in table) == sorted(rows) and {t["dataset"] for t in table} == {"toy"}
    bad_out = argv.index("--out") + 1
    for bad in (["--grid", "0"], ["--chunk-fractions", "0"]):
        with pytest.raises(SystemExit):
            evaluate_grid.main(argv[:bad_out] + [str(tmp_path / "bad")] + argv[bad_out + 1:] + bad)
    assert not (tmp_path / "bad").exists()
    # Two return conditions in one batch: a folder per target, the 0.9 one the same episodes as the run above.
    multi = tmp_path / "multi"
    assert evaluate_grid.main(argv[:bad_out] + [str(multi)] + argv[bad_out + 1:] + ["--target-returns", "0.5", "0.9"]) == 0
    at = {t: json.loads((multi / f"target{t}" / "evaluate.json").read_text()) for t in ("0.9", "0.5")}
    assert [at[t]["meta"]["args"]["target_return"] for t in ("0.9", "0.5")] == [0.9, 0.5]
    assert at["0.9"]["meta"]["batch"] == 2 * 4 * (v + r) and at["0.9"]["meta"]["target_returns"] == [0.9, 0.5]
    for a, b in zip(at["0.9"]["grid"], data["grid"]):
        assert a["delta"] == b["delta"]
        assert a["reported"]["return_mean"] == pytest.approx(b["reported"]["return_mean"], rel=1e-4, abs=1e-3)
        assert a["reported"]["saved_nfe"] == b["reported"]["saved_nfe"]
    chosen = json.loads((multi / "choose_target_return.json").read_text())["chosen"]
    assert chosen["target_return"] in (0.9, 0.5) and (multi / "choose_target_return.png").stat().st_size > 0
    with pytest.raises(SystemExit):
        evaluate_grid.main(argv + ["--target-returns", "0.9", "0.9"])


def test_target_return_flag_reaches_the_planner(dd_run, ens_run, tmp_path, monkeypatch):
    """--target-return: evaluate.py, evaluate_grid.py and episode_trace.py hand it to planner_from_models; a non-finite one is a parse error."""
    import episode_trace
    import evaluate
    import evaluate_grid

    class Stop(Exception):
        pass

    seen = []

    def planner(models, method, **kwargs):
        seen.append(kwargs.get("target_return"))
        raise Stop

    models = ["--env", "hopper", "--diffuser", dd_run[0], "--steps", "4", "--episodes", "1", "--out", str(tmp_path / "o")]
    runs = [(evaluate_grid, models + ["--ensemble", ens_run[0], "--grid", "1"]),
            (evaluate, models + ["--ensemble-nll", ens_run[0], "--methods", "dd"]),
            (episode_trace, ["--env", "hopper", "--diffuser", dd_run[0], "--ensemble", ens_run[0], "--delta", "0.1",
                             "--steps", "4", "--episodes", "1", "--no-progress", "--out", str(tmp_path / "t")])]
    for module, argv in runs:
        monkeypatch.setattr(module, "planner_from_models", planner)
        for extra, want in (([], 0.9), (["--target-return", "0.55"], 0.55)):
            monkeypatch.setattr(sys, "argv", ["x", *argv, *extra])  # evaluate.main parses sys.argv
            with pytest.raises(Stop):
                module.main(argv + extra) if module is not evaluate else module.main()
            assert seen[-1] == want
        monkeypatch.setattr(sys, "argv", ["x", *argv, "--target-return", "inf"])
        with pytest.raises(SystemExit):
            module.main(argv + ["--target-return", "inf"]) if module is not evaluate else module.main()
    assert seen == [0.9, 0.55] * 3
