"""experiments/demo.py: which committed datasets it offers, and a clear error for any other (no compiles)."""

import sys

import pytest

import demo


def test_demo_offers_the_datasets_with_thresholds():
    names = demo.demo_datasets()
    assert "hopper-medium" in names and "hopper-medium-expert" in names
    rows = demo.table1_rows("hopper", "medium")
    assert {r["method"] for r in rows} >= {"dd", "static", "ea_nll", "ea_calibrated"}
    assert demo.table1_rows("hopper", "no-such-dataset") == []
    lines = demo.table1_lines("hopper", "medium")
    assert len(lines) == len(rows)
    for row, line in zip(rows, lines):  # each line shows its own row's method, delta and return
        assert line.split()[0] == row["method"] and f"{row['return_mean']:.1f}" in line
        assert ("delta=" in line) == (row["delta"] is not None)
        assert row["delta"] is None or f"delta={row['delta']:.3g}" in line
    assert all("episodes (" in line and "git " in line for line in lines)


def test_demo_planner_rows_one_ea_row_when_the_thresholds_agree():
    assert [r[2] for r in demo.planner_rows(0.02, 0.01)] == [0.01, 0.02, 0.0]
    assert [r[2] for r in demo.planner_rows(0.01, 0.01)] == [0.01, 0.0]
    assert "both rules" in demo.planner_rows(0.01, 0.01)[0][1]
    assert [r[2] for r in demo.planner_rows(0.05, None)] == [0.05, 0.0]
    assert [r[0] for r in demo.planner_rows(0.02, 0.01)] == ["EA-NLL", "EA-NLL", "DD"]


def test_demo_rejects_an_unknown_dataset(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["demo.py", "--dataset", "walker2d-nope"])
    with pytest.raises(SystemExit):
        demo.main()
    err = capsys.readouterr().err
    assert "walker2d-nope" in err and "hopper-medium" in err
