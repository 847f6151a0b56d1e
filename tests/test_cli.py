"""Training scripts' shared flag handling: defaults, then --tiny, then explicit flags."""

import pytest

from jaxplan.training import DiffuserTrainConfig, EnsembleTrainConfig
from jaxplan.training.cli import config_from_args, training_parser

TINY = {"horizon": 8, "dim": 8, "dim_mults": (1, 2), "diffusion_steps": 5}
OVERRIDES = [("steps", int), ("dim", int), ("dim-mults", lambda s: tuple(int(m) for m in s.split(",")))]


def _parse(argv):
    return training_parser("doc", TINY, OVERRIDES).parse_args(["--dataset", "d.hdf5", "--workdir", "w"] + argv)


def test_defaults_then_tiny_then_flags():
    cfg = config_from_args(DiffuserTrainConfig, _parse([]), TINY)
    assert (cfg.horizon, cfg.dim, cfg.steps) == (100, 128, 1_000_000)  # the paper's defaults
    cfg = config_from_args(DiffuserTrainConfig, _parse(["--tiny", "--steps", "7", "--dim", "16"]), TINY)
    assert (cfg.horizon, cfg.dim, cfg.dim_mults, cfg.steps) == (8, 16, (1, 2), 7)


def test_flags_not_in_the_config_are_ignored_and_bad_values_error():
    cfg = config_from_args(EnsembleTrainConfig, _parse(["--steps", "3", "--dim", "4"]), {})
    assert cfg.steps == 3 and cfg.members == 5  # `dim` is no ensemble field
    with pytest.raises(ValueError):
        config_from_args(DiffuserTrainConfig, _parse(["--tiny", "--steps", "0"]), TINY)  # steps must be >= 1


def _evaluate_file(tmp_path, name, rows, device="cpu", head=None, **args):
    import json
    path = tmp_path / name
    meta = {"commit": "abc", "device": device, "args": {"dataset_name": "medium-expert", "diffuser": None, **args},
            **({"ensemble_head": head} if head else {})}
    path.write_text(json.dumps({"meta": meta, "rows": rows}))
    return str(path)


def _row(method, episodes, ret, delta=0.5):
    return {"env": "hopper", "method": method, "delta": delta, "episodes": episodes, "seed": 0, "return_mean": ret,
            "return_se": 1.0, "saved_nfe": 0.9, "dataset": "medium-expert"}


def test_table1_keeps_table_methods_prefers_more_episodes_and_marks_static_delta(tmp_path):
    import make_table1
    a = _evaluate_file(tmp_path, "a.json", [_row("ea_nll", 10, 2.0), _row("static", 10, 1.0), _row("dt", 10, 45.0)])
    b = _evaluate_file(tmp_path, "b.json", [_row("ea_nll", 50, 90.0), _row("dd", 3, 19.0, 0.0)], device="NVIDIA H100",
                       sample_dtype="bfloat16")
    rows = make_table1.merge(make_table1.rows_from(a) + make_table1.rows_from(b))
    assert [r["method"] for r in rows] == ["dd", "static", "ea_nll"]  # dt is no Table I method; paper's order
    ea = rows[2]
    assert (ea["return_mean"], ea["episodes"], ea["source"]["device"]) == (90.0, 50, "NVIDIA H100")
    assert rows[1]["delta"] is None and rows[0]["delta"] == 0.0
    assert set(ea) >= {"env", "dataset", "method", "return_mean", "return_se", "saved_nfe", "episodes", "delta"}
    table = make_table1.markdown(rows)
    assert "109.1" in table  # the paper's EA-NLL figure sits beside ours
    assert table.count("sampled in bfloat16") == 2 and rows[1]["sample_dtype"] == "float32"  # b's rows say how they sampled
    cal = make_table1.merge(make_table1.rows_from(a, as_calibrated=True))
    assert [r["method"] for r in cal] == ["static", "ea_calibrated"]  # only EA rows are relabelled
    assert cal[1]["source"]["listed_as_calibrated_from"] == "ea_nll" and "listed_as_calibrated_from" not in cal[0]["source"]
    bad = tmp_path / "bad.json"
    bad.write_text("[]")
    with pytest.raises(ValueError):
        make_table1.rows_from(str(bad))
    png = tmp_path / "table1.png"
    make_table1.plot(rows, str(png))  # every dataset's panel, ours where rows exist
    assert png.stat().st_size > 10_000


def test_table1_ties_go_to_the_nll_grid_whatever_the_order(tmp_path):
    import make_table1
    paths = {}
    for head, ret in (("mse", 20.0), ("nll", 10.0)):
        rows = [_row(m, 50, ret) for m in ("dd", "static", f"ea_{head}", "ea_calibrated")]
        paths[head] = _evaluate_file(tmp_path, f"{head}.json", rows, head=head)
    for order in (("mse", "nll"), ("nll", "mse")):
        rows = {r["method"]: r for r in make_table1.merge([r for h in order for r in make_table1.rows_from(paths[h])])}
        assert {m: r["source"]["ensemble_head"] for m, r in rows.items()} == {
            "dd": "nll", "static": "nll", "ea_mse": "mse", "ea_nll": "nll", "ea_calibrated": "nll"}
        assert rows["dd"]["return_mean"] == 10.0 and rows["ea_mse"]["return_mean"] == 20.0


def test_table1_reads_a_device_export_s_training_steps_from_its_committed_copy(tmp_path):
    import hashlib
    import json

    import make_table1
    folder = tmp_path / "models" / "hopper-medium-expert"
    folder.mkdir(parents=True)
    (folder / "diffuser_dim32.msgpack").write_bytes(b"weights")
    (folder / "ensemble_nll.msgpack").write_bytes(b"ensemble")
    files = {"diffuser_dim32.msgpack": {"sha256": hashlib.sha256(b"weights").hexdigest(), "steps": 69200, "device": "H100"},
             "ensemble_nll.msgpack": {"sha256": hashlib.sha256(b"ensemble").hexdigest(), "steps": 9000}}
    (folder / "manifest.json").write_text(json.dumps({"files": files}))
    make_table1.manifest_files.cache_clear()
    run, committed = "runs/device_models/dd_hopper-medium-expert.msgpack", str(folder / "diffuser_dim32.msgpack")
    ens_run, ens = "runs/device_models/ens_nll.msgpack", str(folder / "ensemble_nll.msgpack")
    path = _evaluate_file(tmp_path, "g.json", [_row("dd", 50, 10.0, 0.0), _row("ea_nll", 50, 12.0, 0.1)],
                          diffuser=run, ensemble_nll=ens_run)
    assert make_table1.rows_from(path)[0]["source"]["diffuser_training"] is None  # no manifest beside the run's path
    dd, ea = (r["source"] for r in make_table1.rows_from(path, committed_as=make_table1.committed_paths(
        [f"{run}={committed}", f"{ens_run}={ens}"])))
    assert dd["diffuser_training"] == {"steps": 69200, "device": "H100"}
    for src in (dd, ea):  # DD takes its actions from the ensemble too
        assert src["committed_as"] == {run: committed, ens_run: ens} and src["ensemble_training"] == {"steps": 9000}
    import make_table1 as mt
    grid = {"ensemble": "mse.msgpack", "ensemble_mse": "mse.msgpack"}  # an MSE grid: every row read its one ensemble
    assert mt.ensemble_read("dd", grid) == mt.ensemble_read("ea_mse", grid) == "mse.msgpack"
    both = {"ensemble_mse": "mse", "ensemble_nll": "nll"}  # evaluate.py: DD and Static read the MSE one first
    assert [mt.ensemble_read(m, both) for m in ("dd", "static", "ea_mse", "ea_nll", "ea_calibrated")] == ["mse", "mse", "mse", "nll", "nll"]
    (folder / "diffuser_dim32.msgpack").write_bytes(b"other weights")  # no longer the manifest's bytes
    with pytest.raises(ValueError, match="sha256"):
        make_table1.committed_paths([f"{run}={committed}"])
    with pytest.raises(ValueError, match="RUN=COMMITTED"):
        make_table1.committed_paths([run])


def test_table1_finds_a_device_export_s_committed_copy_by_its_recorded_sha256(tmp_path):
    import json

    import make_table1
    from jaxplan.provenance import model_sha256
    models = tmp_path / "models"
    folder = models / "hopper-medium-expert"
    folder.mkdir(parents=True)
    (folder / "diffuser_dim32.msgpack").write_bytes(b"weights")
    run = tmp_path / "dd_run.msgpack"  # a device call's export, byte for byte the committed file
    run.write_bytes(b"weights")
    shas = model_sha256(diffuser=str(run), ensemble=None, dt=str(tmp_path))  # None and folders are skipped
    assert list(shas) == ["diffuser"]
    (folder / "manifest.json").write_text(json.dumps({"files": {"diffuser_dim32.msgpack": {"sha256": shas["diffuser"], "steps": 291500}}}))
    make_table1.manifest_files.cache_clear()
    make_table1.committed_by_sha256.cache_clear()
    path = tmp_path / "g.json"
    path.write_text(json.dumps({"meta": {"commit": "abc", "device": "H100", "model_sha256": shas,
                                         "args": {"dataset_name": "medium-expert", "diffuser": str(run)}},
                                "rows": [_row("dd", 50, 86.0, 0.0)]}))
    src = make_table1.rows_from(str(path), models_dir=str(models))[0]["source"]
    assert src["diffuser_training"] == {"steps": 291500}
    assert src["committed_as"] == {str(run): str(folder / "diffuser_dim32.msgpack")} and src["found_by_sha256"] == [str(run)]
    other = dict(shas, diffuser="0" * 64)  # bytes no manifest lists: no steps, rather than a wrong guess
    path.write_text(json.dumps({"meta": {"commit": "abc", "model_sha256": other, "args": {"diffuser": str(run)}},
                                "rows": [_row("dd", 50, 86.0, 0.0)]}))
    src = make_table1.rows_from(str(path), models_dir=str(models))[0]["source"]
    assert src["diffuser_training"] is None and "found_by_sha256" not in src


def test_provenance_names_commit_device_and_command(tmp_path, monkeypatch):
    import re

    from jaxplan import provenance

    monkeypatch.delenv("JAXPLAN_GIT_COMMIT", raising=False)
    meta = provenance.run_meta(seeds=3)
    assert re.fullmatch(r"[0-9a-f]{40}(\+dirty)?", meta["commit"]) and meta["seeds"] == 3
    import jax

    on_cpu = jax.devices()[0].platform == "cpu"
    assert ("cores" in meta["device"]) == on_cpu and meta["devices"] >= 1  # a CPU: its model and core count
    monkeypatch.chdir(tmp_path)  # outside any git checkout
    assert provenance.git_commit() == "unknown"
    monkeypatch.setenv("JAXPLAN_GIT_COMMIT", "abc123")  # a snapshot run away from its checkout
    assert provenance.run_meta()["commit"] == "abc123"


@pytest.mark.parametrize("argv, match", [
    (["--batch", "0"], "argument --batch: must be >= 1, got 0"),
    (["--chunk", "0"], "argument --chunk: must be >= 1, got 0"),
    (["--batch", "5", "--batched-steps", "0"], "argument --batched-steps: must be >= 1, got 0"),
    (["--fixed-newton", "-1"], "argument --fixed-newton: must be >= 0, got -1"),
    (["--dim", "2.5"], "argument --dim: must be an integer, got '2.5'"),
    (["--parts", "batched,nope"], "unknown --parts"),
])
def test_timing_rejects_bad_flags_before_building_anything(argv, match, capsys, tmp_path):
    import timing
    with pytest.raises(SystemExit):
        timing.main(argv + ["--out", str(tmp_path / "t")])
    assert match in capsys.readouterr().err
    assert not (tmp_path / "t").exists()  # nothing was written


def test_timing_times_one_ea_episode_as_one_call(tmp_path):
    """`--episode-timing whole`: one compiled call per episode, rows in issue 5's episode_timing.json schema."""
    import json
    import timing
    import numpy as np
    out = tmp_path / "t"
    # The random-weight normalisers' data from a file (as the device scripts do): spares the MJX
    # rollout's compile (~50 s of this test on the CPU).
    ro = tmp_path / "random_obs.npy"
    np.save(ro, np.random.default_rng(0).normal(size=(10, 4, 11)).astype(np.float32))
    assert timing.main(["--dim", "8", "--K", "3", "--horizon", "8", "--episode-steps", "20", "--chunk", "10",
                        "--table-steps", "10", "--parts", "ea_episode,ea_host,ea_split,dt_host", "--episode-timing", "whole",
                        "--delta", "1e9", "--random-obs", str(ro), "--conv-impl", "matmul", "--timed-runs", "2",
                        "--out", str(out)]) == 0
    rows = json.loads((out / "episode_timing.json").read_text())
    assert {r["sample_dtype"] for r in rows} == {"float32"}  # bf16 sampling: test_diffusion (bf16 is slow on CPU)
    assert {r["conv_impl"] for r in rows} == {"matmul"}  # the U-Net's convolutions as GEMMs (nets/conv.py)
    # no Figure 3 pieces, so no second compile; then the same episode rule on the host's MuJoCo C
    assert [r["timed_as"] for r in rows] == ["one call", "host env, one jitted policy call per step",
                                             "host env, decision on the host CPU, sampler on the device"]
    host, split = rows[1], rows[2]
    assert host["env_backend"] == "mujoco-c (host)" and host["episode_length"] == 20 and host["replans"] == 3
    assert split["method"] == "ensemble_action_split" and split["episode_length"] == 20 and split["replans"] == 3
    assert split["episode_return"] == pytest.approx(host["episode_return"], rel=1e-4)  # the same episode
    row = rows[0]
    assert {"env", "method", "steps", "seconds", "compile_seconds", "replans", "unet_params", "device"} <= set(row)
    assert row["method"] == "ensemble_action" and row["steps"] == 20 and row["episode_length"] == 20
    # delta so high that only a plan running out replans: the first plan, then one per horizon of 8 steps
    assert row["replans"] == 3 and row["seconds"] > 0
    # --timed-runs 2: the one call timed twice after its compile, the first reported (its first execution)
    assert len(row["run_seconds"]) == 2 and row["seconds"] == row["run_seconds"][0] and min(row["run_seconds"]) > 0
    assert "later timed runs" in (out / "timing.md").read_text()
    # Table II's DT row in the paper's setting: the host's MuJoCo C, the (random-weight) DT jitted, 10 steps
    (dt,) = json.loads((out / "table2.json").read_text())
    assert dt["method"] == "dt" and dt["env_backend"] == "mujoco-c (host)" and dt["steps"] == 10
    assert dt["seconds"] > 0 and 0 < dt["median_act_seconds"] <= dt["median_step_seconds"]
    assert "| dt | mujoco-c (host) |" in (out / "timing.md").read_text()


def test_bench_host_step_times_every_piece_of_a_host_step(tmp_path):
    """bench_host_step.py end to end at tiny size (it crashed unnoticed in sessions 23-24)."""
    import json
    import bench_host_step
    import numpy as np
    ro = tmp_path / "random_obs.npy"
    np.save(ro, np.random.default_rng(0).normal(size=(10, 4, 11)).astype(np.float32))
    out = tmp_path / "b"
    assert bench_host_step.main(["--dim", "8", "--K", "3", "--horizon", "8", "--repeats", "5", "--conv-impl", "matmul",
                                 "--random-obs", str(ro), "--out", str(out)]) == 0
    row = json.loads((out / "bench_host_step.json").read_text())
    pieces = row["median_ms"]
    assert list(pieces) == list(bench_host_step.PIECES)
    assert "split_decide_after_gym" in pieces
    assert all(v > 0 for v in pieces.values())
    # a plan is K = 3 guided U-Net calls; the no-op dispatch does no work at all
    assert pieces["plan"] > pieces["dispatch"]
    assert row["conv_impl"] == "matmul" and row["sample_dtype"] == "float32" and row["K"] == 3
    assert "| split_replan |" in (out / "bench_host_step.md").read_text()
    # --pieces: a subset in the table's order; a misspelt name is refused before any work
    assert bench_host_step._piece_list("gym, split_decide") == ("split_decide", "gym")
    import argparse
    import pytest
    with pytest.raises(argparse.ArgumentTypeError, match="split_decid"):
        bench_host_step._piece_list("split_decid")


def test_bench_env_compiles_ahead_and_keeps_every_timed_run(tmp_path):
    """bench_env.py end to end at tiny size: the MJX row's best of --repeats runs and the Gymnasium row."""
    import json
    import bench_env
    import jax
    out = tmp_path / "be"
    assert bench_env.main(["--env", "hopper", "--batch", "2", "--steps", "3", "--repeats", "2", "--gym-steps", "30",
                           "--out", str(out)]) == 0
    gym, mjx = json.loads((out / "bench_env.json").read_text())
    assert gym["impl"] == "gymnasium-cpu" and gym["steps"] == 30 and gym["run_seconds"] == [gym["seconds"]]
    assert mjx["impl"] == "mjx" and (mjx["B"], mjx["steps"]) == (2, 3) and mjx["compile_s"] > 0
    assert len(mjx["run_seconds"]) == 2 and mjx["seconds"] == min(mjx["run_seconds"]) > 0
    assert mjx["run_seconds"][0] < mjx["compile_s"] / 2  # the first timed run reused the ahead-of-time program
    assert mjx["steps_per_s"] == pytest.approx(2 * 3 / mjx["seconds"])
    assert mjx["ls_iterations"] == 8 and mjx["rk4_unroll"] == 1  # rolled by default
    table = (out / "bench_env.md").read_text().splitlines()
    assert "first run s" in table[0] and len(table) == 4


def test_bench_training_forward_rows_keep_the_schema_the_device_script_reads(tmp_path):
    """bench_training.py sampling/forward at smoke size, both convolution impls; issues25_call.sh's
    `fastest` picks the --sample-dtype/--conv-impl of the fastest forward by these keys."""
    import json
    import bench_training
    out = tmp_path / "bt"
    assert bench_training.main(["--smoke", "--parts", "sampling,forward", "--dtypes", "float32", "--sample-batches", "1",
                                "--forward-rows", "2", "--conv-impls", "xla", "matmul", "--out", str(out)]) == 0
    res = json.loads((out / "bench_training.json").read_text())
    fwd = [v for k, v in res["forward"].items() if k.split("_")[0] == "r2"]
    assert sorted(v["conv_impl"] for v in fwd) == ["matmul", "xla"]
    assert all(v["dtype"] == "float32" and v["latency_s"] > 0 and v["flops_per_s"] > 0 for v in fwd)
    samp = list(res["sampling"].values())
    assert sorted(v["conv_impl"] for v in samp) == ["matmul", "xla"]
    # the same plan's FLOPs whichever way the convolutions are computed
    assert samp[0]["flops_per_plan"] == samp[1]["flops_per_plan"] > 0
    assert all(v["latency_over_floor"] > 1 for v in samp)  # nothing runs faster than the matmul-rate floor


def test_bounded_int_types():
    import argparse
    from jaxplan.cli import non_negative_int, positive_int
    assert positive_int("3") == 3 and non_negative_int("0") == 0
    for parse, bad in ((positive_int, "0"), (positive_int, "-2"), (non_negative_int, "-1"), (positive_int, "x")):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(bad)


def test_run_with_bar_counts_the_pieces_it_is_told_of_and_returns_the_result(capsys):
    import jax.numpy as jnp
    from jaxplan.cli import run_with_bar

    def run(x, progress):
        progress(3)
        progress(4)
        return {"y": jnp.asarray(x) + 1}

    out = run_with_bar(run, (1,), 7, "pieces", progress=True)
    assert int(out["y"]) == 2
    bar = capsys.readouterr().out
    assert "pieces" in bar and "7/7" in bar
    assert run_with_bar(run, (2,), 7, "quiet", progress=False)["y"] == 3 and "quiet" not in capsys.readouterr().out
    assert run_with_bar(run, (2,), 7, "logged", progress=False, log_lines=True)["y"] == 3
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split(" at ")[0] for ln in lines] == ["logged: 3/7 env steps", "logged: 7/7 env steps"]


def test_evaluate_grid_chooses_on_validation_episodes_only():
    """evaluate_grid.py: EA's delta by validation return, ea_calibrated's by validation saved NFE; reported columns unused."""
    import numpy as np
    import evaluate_grid
    deltas = np.array([0.0, 0.1, 0.2, 0.5, np.inf])  # DD, three thresholds, Static
    v, r = 2, 3
    score = np.zeros((5, v + r))
    score[:, :v] = [[50, 50], [48, 48], [46, 46], [30, 30], [5, 5]]  # validation: 0.2 is the last within 5 of DD
    score[:, v:] = [[50] * 3, [10] * 3, [10] * 3, [60] * 3, [5] * 3]  # reported: would favour 0.5
    steps = np.full((5, v + r), 10)
    replans = np.zeros((5, v + r), int)
    replans[:, :v] = [[10, 10], [6, 6], [2, 2], [1, 1], [1, 1]]  # validation saved: 0, .4, .8, .9, .9
    replans[:, v:] = [[10] * 3, [1] * 3, [1] * 3, [1] * 3, [1] * 3]
    out = {"score": score, "replans": replans, "steps": steps}
    val = [evaluate_grid.summarize(out, i, slice(0, v)) for i in range(5)]
    rep = [evaluate_grid.summarize(out, i, slice(v, v + r)) for i in range(5)]
    assert val[2]["saved_nfe"] == pytest.approx(0.8) and rep[0]["episodes"] == 3 and rep[0]["return_se"] == 0.0
    assert evaluate_grid.choose(deltas, val, tolerance=5.0, target_saved=0.85) == (2, 3)
    assert evaluate_grid.choose(deltas, val, tolerance=25.0, target_saved=0.95) == (3, 3)  # no value reaches 95%: the largest
    assert evaluate_grid.choose(deltas, val, tolerance=0.0, target_saved=0.3)[0] == 1  # none within 0: the smallest threshold
    hit, miss = evaluate_grid.calibration_rule(val[3], 0.85), evaluate_grid.calibration_rule(val[3], 0.95)
    assert hit == {"rule": "smallest grid delta with validation saved NFE >= 0.85", "target_reached": True}
    assert miss["target_reached"] is False and "no grid delta reached" in miss["rule"]  # the fallback says so


def test_plot_training_reads_logs_smooths_and_draws(tmp_path, capsys):
    import json

    import numpy as np
    import plot_training
    assert np.allclose(plot_training.smooth(np.array([1.0, 3.0, 5.0, 7.0]), 2), [1.0, 2.0, 4.0, 6.0])
    logs = []
    for name, n, loss in (("a", 5, 1.0), ("b", 3, 2.0)):
        run = tmp_path / name
        run.mkdir()
        lines = [{"config": {}}] + [{"step": 100 * (i + 1), "loss": loss / (i + 1), "seconds": 2.0} for i in range(n)]
        (run / "log.jsonl").write_text("\n".join(json.dumps(r) for r in lines) + "\n")
        logs.append(str(run))  # a workdir: its log.jsonl is read
    c = plot_training.read_curve(logs[0])
    assert c["step"].tolist() == [100, 200, 300, 400, 500] and c["seconds"][-1] == 10.0  # config line skipped
    out = tmp_path / "loss.png"
    assert plot_training.main(logs + ["--window", "1", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert "loss at step 300" in table and "| a | 500 | 10.0 | 0.2000 | 0.3333 |" in table
    assert out.stat().st_size > 10_000
    empty = tmp_path / "empty.jsonl"
    empty.write_text('{"config": {}}\n')
    with pytest.raises(SystemExit):
        plot_training.main([str(empty)])
    with pytest.raises(SystemExit):
        plot_training.main(logs + ["--labels", "only one"])


def test_ablation_takes_m_members_from_the_one_asked_for():
    from collections import namedtuple

    import numpy as np
    from ablation_ensemble import pick_members

    from jaxplan.planners.build import LoadedModels
    from jaxplan.training.config import EnsembleTrainConfig
    params = namedtuple("Params", "diffuser ensemble")("dd", {"w": np.arange(15.0).reshape(5, 3)})
    models = LoadedModels(None, EnsembleTrainConfig(members=5), params)
    two = pick_members(models, range(2))
    assert two.ensemble_config.members == 2 and two.params.ensemble["w"].tolist() == [[0, 1, 2], [3, 4, 5]]
    late = pick_members(models, range(1, 5))  # members 1..4 (--skip 1): the same count, one member swapped
    assert late.params.ensemble["w"][:, 0].tolist() == [3, 6, 9, 12] and late.params.diffuser == "dd"
    for m, skip in ((6, 0), (5, 1), (0, 0), (2, -1)):
        with pytest.raises(ValueError, match="members"):
            pick_members(models, range(skip, skip + m))
    gap = pick_members(models, (0, 4))
    assert gap.ensemble_config.members == 2 and gap.params.ensemble["w"][:, 0].tolist() == [0, 12]
    for ids in ((), (1, 1), (5,), (-1,)):
        with pytest.raises(ValueError, match="members"):
            pick_members(models, ids)


def test_ablation_draws_several_runs_from_their_json_files(tmp_path, capsys):
    import json

    import ablation_ensemble
    paths = []
    for delta, skip in ((0.05, 0), (0.1, 1)):
        rows = [{"env": "hopper", "members": m, "first_member": skip, "delta": delta, "episodes": 10,
                 "return_mean": 5.0 * m, "return_se": 1.0, "saved_nfe": 0.9} for m in (2, 3, 4)]
        path = tmp_path / f"d{delta}.json"
        path.write_text(json.dumps({"commit": "abc", "rows": rows}))
        paths.append(str(path))
    series = ablation_ensemble.read_rows(paths)
    assert [ablation_ensemble.series_label(s) for s in series] == ["delta 0.05", "delta 0.1, members from 1"]
    out = tmp_path / "fig.png"
    ablation_ensemble.main(["--plot-from", *paths, "--out", str(out)])
    assert out.stat().st_size > 10_000 and "drew 2 runs" in capsys.readouterr().out
    (tmp_path / "bad.json").write_text(json.dumps({"rows": [{"delta": 0.1}]}))  # a sweep_delta file, say
    for argv in (["--plot-from", str(tmp_path / "bad.json")], ["--delta", "0.1"]):
        with pytest.raises(SystemExit):
            ablation_ensemble.main(argv + ["--out", str(tmp_path / "x.png")])


def test_ablation_subsets_are_distinct_seeded_and_start_with_the_first_members():
    import numpy as np
    from ablation_ensemble import member_subsets, summarize
    assert member_subsets(5, 4, 10) == [(0, 1, 2, 3), (0, 1, 2, 4), (0, 1, 3, 4), (0, 2, 3, 4), (1, 2, 3, 4)]  # all 5
    three = member_subsets(5, 2, 3, seed=1)
    assert len(three) == 3 == len(set(three)) and three[0] == (0, 1) and three == member_subsets(5, 2, 3, seed=1)
    assert member_subsets(5, 5, 3) == [(0, 1, 2, 3, 4)]
    with pytest.raises(ValueError):
        member_subsets(5, 6, 2)
    runs = [{"replans": 10, "steps": 100}, {"replans": 30, "steps": 100}]
    row = summarize(2, runs, [np.array([1.0, 3.0]), np.array([5.0, 7.0])])
    assert row["return_mean"] == 4.0 and row["saved_nfe"] == 0.8 and row["subsets"] == 2
    assert row["return_se"] == pytest.approx(np.std([2.0, 6.0], ddof=1) / np.sqrt(2))  # over the subsets' means
    one = summarize(5, runs[:1], [np.array([1.0, 3.0])])
    assert one["return_se"] == pytest.approx(np.std([1.0, 3.0], ddof=1) / np.sqrt(2))  # one subset: over episodes


def _grid_file(tmp_path, target, dd_val, ea, device="cpu", head="nll", **over):
    """An evaluate_grid.py result at one target return: DD, EA rows [(delta, val return, val saved, rep return, rep saved)], Static."""
    import json

    def part(ret, saved):
        return {"return_mean": ret, "return_se": 1.0, "saved_nfe": saved, "episodes": 10, "mean_episode_length": 900.0}

    grid = [{"delta": 0.0, "validation": part(dd_val, 0.0), "reported": part(dd_val - 1, 0.0)}]
    grid += [{"delta": d, "validation": part(vr, vs), "reported": part(rr, rs)} for d, vr, vs, rr, rs in ea]
    grid.append({"delta": None, "validation": part(2.0, 0.98), "reported": part(1.0, 0.98)})
    ok = [g for g in grid[1:-1] if g["validation"]["return_mean"] >= dd_val - 5] or grid[1:2]
    rows = [{"method": f"ea_{head}", "delta": ok[-1]["delta"], **ok[-1]["reported"], "validation": ok[-1]["validation"]}]
    args = {"env": "walker2d", "dataset_name": "medium-expert", "seed": 0, "validation_episodes": 10, "episodes": 50,
            "steps": 1000, "target_return": target, **over}
    meta = {"commit": "abc", "device": device, "args": args, "ensemble_head": head, "model_sha256": {"diffuser": "d", "ensemble": "e"}}
    path = tmp_path / f"grid_{target}_{len(list(tmp_path.iterdir()))}.json"
    path.write_text(json.dumps({"meta": meta, "rows": rows, "grid": grid}))
    return str(path)


def test_choose_target_return_picks_across_targets_on_validation_and_checks_its_inputs(tmp_path, capsys):
    import json

    import choose_target_return as ct

    ref = _grid_file(tmp_path, 0.9, 80.0, [(0.01, 78.0, 0.12, 72.0, 0.12), (0.05, 40.0, 0.7, 38.0, 0.7)])
    low = _grid_file(tmp_path, 0.7, 74.0, [(0.02, 79.0, 0.38, 79.0, 0.37), (0.05, 60.0, 0.75, 62.0, 0.77)], device="gpu")
    out = tmp_path / "out"
    assert ct.main([ref, low, "--out", str(out)]) == 0
    res = json.loads((out / "choose_target_return.json").read_text())
    assert (res["chosen"]["target_return"], res["chosen"]["delta"]) == (0.7, 0.02)  # 79 >= 80 - 5, and it saves most
    assert res["chosen"]["reference_dd"]["reported"]["return_mean"] == 79.0 and res["chosen"]["device"] == "gpu"
    assert res["goal"] == {"within_5_of_reference_dd": True, "saved_at_least_85": False}
    assert [t["target_return"] for t in res["targets"]] == [0.9, 0.7] and (out / "choose_target_return.png").stat().st_size > 0
    assert "goal not met (fails: saved_at_least_85)" in capsys.readouterr().out
    strict = ct.main([ref, low, "--tolerance", "0.5", "--out", str(out)])  # nothing within 0.5: 0.9's own choice stands
    res = json.loads((out / "choose_target_return.json").read_text())
    assert strict == 0 and (res["chosen"]["target_return"], res["chosen"]["delta"]) == (0.9, 0.01)
    for bad, match in ((["--reference-target", "0.8"], "no file at the reference target"),
                       ([_grid_file(tmp_path, 0.6, 60.0, [(0.05, 50.0, 0.8, 50.0, 0.8)], head="mse")], "ensemble head"),
                       ([_grid_file(tmp_path, 0.6, 60.0, [(0.05, 50.0, 0.8, 50.0, 0.8)], seed=3)], "seed"),
                       ([_grid_file(tmp_path, 0.7, 60.0, [(0.05, 50.0, 0.8, 50.0, 0.8)])], "one file per target")):
        with pytest.raises(SystemExit):
            ct.main([ref, low, *bad, "--out", str(out)])
        assert match in capsys.readouterr().err


def test_make_target_table_gathers_the_choices_beside_dd_at_0_9_and_checks_its_inputs(tmp_path, capsys):
    import json

    import choose_target_return as ct
    import make_target_table as mt

    ref = _grid_file(tmp_path, 0.9, 80.0, [(0.01, 78.0, 0.12, 72.0, 0.12), (0.05, 40.0, 0.9, 38.0, 0.9)])
    low = _grid_file(tmp_path, 0.7, 74.0, [(0.02, 79.0, 0.88, 76.0, 0.87), (0.05, 60.0, 0.95, 62.0, 0.96)], device="gpu")
    nll, mse = tmp_path / "nll", tmp_path / "mse"
    assert ct.main([ref, low, "--out", str(nll)]) == 0
    ref_m = _grid_file(tmp_path, 0.9, 70.0, [(0.01, 69.0, 0.9, 68.0, 0.9)], head="mse")
    assert ct.main([ref_m, _grid_file(tmp_path, 0.7, 60.0, [(0.01, 50.0, 0.95, 50.0, 0.95)], head="mse"), "--out", str(mse)]) == 0
    files = [str(nll / "choose_target_return.json"), str(mse / "choose_target_return.json")]
    out = tmp_path / "t" / "table.json"
    assert mt.main([*files, "--out", str(out)]) == 0
    rows = json.loads(out.read_text())
    nll_rows = [r for r in rows if r["head"] == "nll"]
    assert [(r["method"], r["target_return"]) for r in nll_rows] == [("dd", 0.9), ("dd", 0.7), ("ea_nll", 0.7)]
    dd09, dd07, ea = nll_rows
    assert (dd09["return_mean"], dd07["return_mean"], dd07["device"]) == (79.0, 73.0, "gpu")  # reported = validation - 1
    assert (ea["delta"], ea["return_mean"], ea["saved_nfe"]) == (0.02, 76.0, 0.87)
    assert ea["goal"] == {"vs_dd_at_0.9": True, "vs_dd_at_chosen_target": True}  # 76 >= 79 - 5, 87% saved
    assert (ea["source"]["grid"], ea["source"]["commit"], dd09["source"]["grid"]) == (low, "abc", ref)
    mse_rows = [r for r in rows if r["head"] == "mse"]  # 0.7's 50 is not within 5 of 69: 0.9's own choice stands
    assert [(r["method"], r["target_return"]) for r in mse_rows] == [("dd", 0.9), ("ea_mse", 0.9)]
    assert (out.parent / "table.png").stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert "| walker2d medium-expert | nll | 79.0 +- 1.0 | 0.7, 0.02 | 73.0 +- 1.0 | 76.0 +- 1.0 | 87.0% | met / met | 78.8 / 80.4 at 89.7% |" in printed
    (tmp_path / "grid.json").write_text(json.dumps({"meta": {}, "rows": [], "grid": []}))  # an evaluate_grid.py file, say
    for bad, match in (([files[0], files[0]], "one file per dataset and head"), ([str(tmp_path / "grid.json")], "not a choose_target_return.py result"),
                       ([files[0], "--out", str(tmp_path / "x.png")], "a .json path")):
        with pytest.raises(SystemExit):
            mt.main([*bad] if "--out" in bad else [*bad, "--out", str(out)])
        assert match in capsys.readouterr().err


def test_sweep_delta_draws_figure_4_from_grid_and_sweep_files(tmp_path, capsys):
    import json

    import sweep_delta

    def point(ret, saved):
        return {"return_mean": ret, "return_se": 1.5, "saved_nfe": saved, "episodes": 50}
    grid = {"grid": [{"delta": 0.0, "reported": point(100.0, 0.0)}, {"delta": 0.001, "reported": point(90.0, 0.95)},
                     {"delta": 0.01, "reported": point(70.0, 0.97)}, {"delta": None, "reported": point(6.0, 0.98)}],
            "meta": {"ensemble_head": "mse"}}
    (tmp_path / "evaluate.json").write_text(json.dumps(grid))
    label, rows, static = sweep_delta.read_series(str(tmp_path / "evaluate.json"))
    assert label == "MSE head, 50 episodes" and static == 6.0  # Static leaves the curve for its own level line
    assert [r["delta"] for r in rows] == [0.0, 0.001, 0.01] and rows[1]["return_mean"] == 90.0 and rows[2]["saved_nfe"] == 0.97
    sweep = {"rows": [{"delta": d, "return_mean": 10.0 - d, "return_se_over_seeds": 1.0, "saved_nfe": d / 2} for d in (0.0, 0.1, 0.5)]}
    (tmp_path / "sweep.json").write_text(json.dumps(sweep))
    assert sweep_delta.read_series(str(tmp_path / "sweep.json"))[0] == "sweep"
    out = tmp_path / "fig4.png"
    sweep_delta.main(["--plot-from", str(tmp_path / "evaluate.json"), str(tmp_path / "sweep.json"), "--paper", "--out", str(out)])
    assert out.stat().st_size > 10_000 and "drew 2 series" in capsys.readouterr().out
    (tmp_path / "bad.json").write_text(json.dumps({"rows": [{"members": 2, "return_mean": 1.0}]}))  # an ablation file, say
    with pytest.raises(SystemExit, match="neither a sweep_delta.json"):
        sweep_delta.read_series(str(tmp_path / "bad.json"))


def test_compare_grids_draws_and_tabulates_grids_side_by_side(tmp_path, capsys):
    import json

    import compare_grids

    def point(ret, saved):
        return {"return_mean": ret, "return_se": 1.0, "saved_nfe": saved, "episodes": 50, "mean_episode_length": 900.0}

    def grid(points, chosen):
        return {"meta": {"device": "CPU", "args": {"env": "walker2d", "dataset_name": "medium-expert"}},
                "rows": [{"method": "ea_nll", "delta": chosen}],
                "grid": [{"delta": d, "reported": point(r, s)} for d, r, s in points]}
    a = grid([(0.0, 80.0, 0.0), (0.1, 70.0, 0.5), (0.2, 20.0, 0.9), (None, 1.0, 0.98)], 0.1)
    b = grid([(0.0, 70.0, 0.0), (0.1, 72.0, 0.8), (0.2, 66.0, 0.86), (None, 3.0, 0.98)], 0.2)
    paths = []
    for name, g in (("a.json", a), ("b.json", b)):
        (tmp_path / name).write_text(json.dumps(g))
        paths.append(str(tmp_path / name))
    assert compare_grids.first_past(a["grid"])["delta"] == 0.2 and compare_grids.first_past(a["grid"], 0.95) is None  # Static excluded
    out = tmp_path / "cmp.png"
    assert compare_grids.main([*paths, "--labels", "old", "new", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert out.stat().st_size > 10_000 and "drew 2 grids" in printed
    assert "| old | 0.2 | 20.0 +- 1.0 | 90.0% | 900 | first >= 85% saved |" in printed  # 60 under its DD
    assert "| new | 0.2 | 66.0 +- 1.0 | 86.0% | 900 | ea_nll, first >= 85% saved (within 5 of DD) |" in printed
    assert "| old | inf | 1.0 +- 1.0 | 98.0% | 900 | static |" in printed and "| old | 0 | 80.0 +- 1.0 | 0.0% | 900 | dd |" in printed
    (tmp_path / "bad.json").write_text(json.dumps({"rows": [{"delta": 0.1, "return_mean": 1.0}]}))  # a sweep file, say
    with pytest.raises(SystemExit, match="not an evaluate_grid.py"):
        compare_grids.main([str(tmp_path / "bad.json"), "--out", str(out)])
    with pytest.raises(SystemExit):
        compare_grids.main([*paths, "--labels", "one", "--out", str(out)])
    assert "2 files but 1 labels" in capsys.readouterr().err
