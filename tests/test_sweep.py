"""Sweeps and tuning on Dask (sweep/tune issue): a 2-worker LocalCluster gives the rows of serial
runs bit for bit; a broken point is a row, not a crash; Ctrl-C keeps the finished rows; bad keys
are refused before any task starts; the files and the heatmap; tune finds a design that survives
2 samples of unmodelled delay, as predicted and in simulation, and its TOML runs."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("dask.distributed")
pytest.importorskip("optuna")

from npgmv_robotics.analysis import sweep  # noqa: E402
from npgmv_robotics.app.cli import main  # noqa: E402
from npgmv_robotics.errors import ConfigError  # noqa: E402
from npgmv_robotics.scenario.schema import load_config  # noqa: E402
from npgmv_robotics.scenario.setup import Setup  # noqa: E402

SHORT = ["trajectory.settle_s=0.2"]


def two_link_tasks():
    points = sweep.plan_grid({"controller.rho": [1.0, 0.05], "controller.horizon": [0, 5]})
    return sweep.make_tasks("paper-two-link", SHORT, points)


@pytest.mark.slow  # a Dask LocalCluster
def test_dask_rows_equal_serial_rows_bit_for_bit():
    tasks = two_link_tasks()
    serial = sweep.run_serial(tasks)
    parallel, interrupted = sweep.run_on_dask(tasks, workers=2)
    assert not interrupted and len(parallel) == len(serial) == 4
    for a, b in zip(serial, parallel):
        assert a["status"] == b["status"] == "ok"
        assert a["rms_error_rad"] == b["rms_error_rad"]  # bit for bit
        assert a["pole_radius"] == b["pole_radius"] and a["delay_margin"] == b["delay_margin"]
        assert (a["controller.rho"], a["controller.horizon"]) == (
            b["controller.rho"],
            b["controller.horizon"],
        )
    # and the same as the CLI's `run` of that point
    setup = Setup.from_config(
        load_config("paper-two-link", [*SHORT, "controller.rho=0.05", "controller.horizon=5"])
    )
    result = setup.run()
    rms = np.sqrt(np.mean((result.q_ref - result.q) ** 2, axis=0))
    np.testing.assert_array_equal(rms, serial[3]["rms_error_rad"])


@pytest.mark.slow  # a Dask LocalCluster
def test_a_broken_point_is_a_row_and_the_sweep_finishes():
    # the second arm does not exist: only the first point's Setup is built before the sweep
    points = sweep.plan_grid({"robot.model": ["ur5", "no_such_arm", "ur10"]})
    tasks = sweep.make_tasks("arm", ["trajectory.dwell_s=0.1", "trajectory.settle_s=0.1"], points)
    rows, _ = sweep.run_on_dask(tasks, workers=2, margins=False)
    assert [r["status"] for r in rows] == ["ok", "error", "ok"]
    assert rows[1]["error"].startswith("robot.model: unknown example-robot-data model")
    assert rows[1]["rms_error_max_rad"] is None if "rms_error_max_rad" in rows[1] else True
    assert rows[0]["rms_error_max_rad"] < 0.01 and rows[2]["rms_error_max_rad"] < 0.01


@pytest.mark.slow  # a Dask LocalCluster
def test_ctrl_c_keeps_the_finished_rows(monkeypatch):
    import dask.distributed

    real = dask.distributed.as_completed

    def interrupted_after_one(futures):
        for i, future in enumerate(real(futures)):
            if i == 1:
                raise KeyboardInterrupt
            yield future

    monkeypatch.setattr(dask.distributed, "as_completed", interrupted_after_one)
    rows, interrupted = sweep.run_on_dask(two_link_tasks(), workers=2, margins=False)
    assert interrupted and len(rows) == 1 and rows[0]["status"] == "ok"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--grid", "controller.bogus=1,2"], "controller.bogus: unknown key"),
        (["--grid", "controller.horizon=1,-3"], "controller.horizon: must be >= 0"),
        (["--vary", "plant.mass_scale=2:1"], "--vary: expected KEY=LO:HI"),
        (["--grid", "controller.rho"], "--grid: expected KEY=V1,V2"),
        (["--grid", "controller.rho=1,2", "--out", "rows.xlsx"], "must end in .parquet, .csv"),
        (["--grid", "controller.rho=1,2", "--out", "/nonexistent/rows.csv"], "does not exist"),
    ],
)
def test_bad_sweeps_are_refused_before_any_task_starts(args, message, capsys, monkeypatch):
    def no_dask(*a, **k):
        raise AssertionError("a task was started")

    monkeypatch.setattr(sweep, "run_on_dask", no_dask)
    assert main(["sweep", "paper-two-link", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


@pytest.mark.slow  # a sweep on Dask
def test_sweep_cli_writes_parquet_csv_and_a_heatmap(tmp_path, capsys):
    import pyarrow.parquet as pq

    out, csv_out, png = tmp_path / "rows.parquet", tmp_path / "rows.csv", tmp_path / "heat.png"
    args = [
        "sweep",
        "paper-two-link",
        "--set",
        SHORT[0],
        "--grid",
        "controller.rho=1,0.05",
        "--vary",
        "plant.mass_scale=0.9:1.1",
        "--samples",
        "2",
        "--seed",
        "3",
        "--workers",
        "2",
        "--no-margins",
        "--json",
    ]
    assert main([*args, "--out", str(out), "--plot", str(png)]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)
    table = pq.read_table(out).to_pydict()
    assert table["controller.rho"] == [1.0, 1.0, 0.05, 0.05]
    assert table["rms_error_joint1_rad"] == [r["rms_error_rad"][0] for r in rows]
    scales = sorted(set(table["plant.mass_scale"]))
    assert len(scales) == 2 and all(0.9 <= s <= 1.1 for s in scales)  # seeded, the same 2 draws
    assert png.stat().st_size > 10_000
    assert main([*args, "--serial", "--out", str(csv_out)]) == 0
    capsys.readouterr()
    lines = csv_out.read_text().splitlines()
    assert lines[0].startswith("index,controller.rho,plant.mass_scale,status,rms_error_joint1_rad")
    assert len(lines) == 5


def test_planner():
    assert sweep.plan_grid({"a.x": [1, 2], "a.y": [3]}) == [
        {"a.x": 1, "a.y": 3},
        {"a.x": 2, "a.y": 3},
    ]
    draws = sweep.plan_monte_carlo(
        {"plant.delay": (0, 3), "plant.mass_scale": (0.5, 2.0)}, 50, seed=1
    )
    assert draws == sweep.plan_monte_carlo(
        {"plant.delay": (0, 3), "plant.mass_scale": (0.5, 2.0)}, 50, seed=1
    )
    assert {d["plant.delay"] for d in draws} <= {0, 1, 2, 3}
    assert all(isinstance(d["plant.delay"], int) for d in draws)
    assert all(0.5 <= d["plant.mass_scale"] <= 2.0 for d in draws)
    with pytest.raises(ConfigError, match="--samples"):
        sweep.plan_monte_carlo({"plant.delay": (0, 1)}, 0)


@pytest.mark.slow  # Optuna on Dask
def test_tune_finds_a_design_that_survives_two_samples_of_delay(tmp_path, capsys):
    out = tmp_path / "tuned.toml"
    assert (
        main(
            [
                "tune",
                "paper-two-link",
                "--min-delay-margin",
                "2",
                "--trials",
                "60",
                "--seed",
                "0",
                "--workers",
                "2",
                "--out",
                str(out),
                "--json",
            ]
        )
        == 0
    )
    result = json.loads(capsys.readouterr().out)
    best = result["best"]
    assert best["feasible"] and best["margins"]["delay_margin"] >= 2
    assert best["margins"]["pole_radius"] < 1
    assert [f["delay_margin"] for f in result["front"]][:3] == [0, 1, 2]
    assert "delay margin" in out.read_text().splitlines()[1]
    # its TOML runs, and survives 2 samples of unmodelled delay in simulation too
    for delay in (0, 2):
        assert (
            main(
                [
                    "run",
                    str(out),
                    "--set",
                    f"plant.delay={delay}",
                    "--set",
                    "controller.delay=0",
                    "--json",
                ]
            )
            == 0
        )
        record = json.loads(capsys.readouterr().out)
        assert record["status"] == "ok" and record["saturated_fraction"] < 0.01
        # computed torque at the paper's gains: 3.3e-4 nominal, 3.9e-4 with 2 samples of delay
        assert max(record["rms_error_rad"]) < 10 * best["nominal_rms_max_rad"] + 1e-4


@pytest.mark.slow  # Optuna on Dask, twice
def test_tune_is_reproducible_whatever_the_workers():
    from npgmv_robotics.analysis.tune import tune

    a = tune("paper-two-link", SHORT, trials=8, seed=5, batch=4, serial=True)
    b = tune("paper-two-link", SHORT, trials=8, seed=5, batch=4, workers=2)
    assert [t["params"] for t in a["trials"]] == [t["params"] for t in b["trials"]]
    assert [t["value"] for t in a["trials"]] == [t["value"] for t in b["trials"]]


KILLED_WORKER_SCRIPT = """
import os, sys
from npgmv_robotics.analysis import sweep
from npgmv_robotics.app.cli import main

def die_on_point_1(task, margins=True):  # pickled by value (defined in __main__)
    if task["index"] == 1:
        os._exit(9)  # the worker killed under it: a segfault, the OOM killer
    return {"index": task["index"], **task["point"], "status": "ok", "error": None}

if __name__ == "__main__":  # the workers import this file again
    sweep.run_point = die_on_point_1
    sys.exit(main(["sweep", "paper-two-link", "--grid", "controller.rho=1,0.5,0.25",
                   "--no-margins", "--quiet", "--workers", "1", "--out", sys.argv[1]]))
"""


@pytest.mark.slow  # a Dask LocalCluster whose worker dies (and is restarted, three times)
def test_a_point_that_kills_its_worker_is_an_error_row_and_the_sweep_finishes(tmp_path):
    import csv
    import subprocess
    import sys

    script, out = tmp_path / "killer.py", tmp_path / "rows.csv"
    script.write_text(KILLED_WORKER_SCRIPT)
    proc = subprocess.run(
        [sys.executable, str(script), str(out)], capture_output=True, text=True, timeout=240
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = list(csv.DictReader(out.open()))
    assert [r["index"] for r in rows] == ["0", "1", "2"]
    # point 2 may be queued on the same worker when it dies, and then share its fate
    assert rows[0]["status"] == "ok" and rows[1]["status"] == "error"
    for row in rows[1:]:
        assert (
            row["status"] == "ok"
            or "the worker running this point died (KilledWorker" in (row["error"])
        )
    assert "internal error" not in proc.stderr


def test_rows_are_written_whatever_the_case_of_the_suffix(tmp_path):
    rows = [{"index": 0, "controller.rho": 1.0, "status": "ok", "error": None}]
    for name in ("ROWS.CSV", "rows.Parquet"):
        sweep.write_rows(rows, str(tmp_path / name))
        assert (tmp_path / name).stat().st_size > 0
