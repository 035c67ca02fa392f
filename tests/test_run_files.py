"""Runs as data (issue 24): run/compare --out to Parquet and to a ROS 2 bag (MCAP), load_run,
the plot command, and the metrics computed again from a saved run."""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest

import npgmv_robotics as npg
from npgmv_robotics.app.cli import main
from npgmv_robotics.errors import BadArgument
from npgmv_robotics.loop.run_io import SavedRun, joint_units, read_runs, save_runs, saved_metrics

pq = pytest.importorskip("pyarrow.parquet")
rosbag2 = pytest.importorskip("rosbags.rosbag2")

SHORT = ["--set", "controller.horizon=2"]


def _run(tmp_path, name: str, capsys) -> tuple[dict, str]:
    path = str(tmp_path / name)
    assert main(["run", "paper-two-link", *SHORT, "--json", "--quiet", "--out", path]) == 0
    return json.loads(capsys.readouterr().out), path


def test_run_out_parquet_holds_the_series_per_joint_and_gives_the_printed_metrics(
    tmp_path, capsys, setup_of
):
    record, path = _run(tmp_path, "run.parquet", capsys)
    assert os.listdir(tmp_path) == ["run.parquet"]  # written atomically: no temporary left
    table = pq.read_table(path)
    names = setup_of("paper-two-link", "controller.horizon=2").robot.joint_names_v
    for signal in ("q", "v", "q_ref", "tau_cmd", "tau", "error"):
        for name in names:
            assert f"{signal}.{name}" in table.column_names
    field = table.schema.field(f"tau.{names[1]}")
    assert (
        field.metadata[b"unit"] == "N·m".encode() and field.metadata[b"joint"] == names[1].encode()
    )
    assert table.schema.field(f"q.{names[0]}").metadata[b"unit"] == b"rad"
    document = json.loads(table.schema.metadata[b"npgmv_robotics"])
    assert document["scenario"]["name"] == "paper-two-link"
    assert document["scenario"]["keys"]["controller.horizon"] == 2
    assert (
        document["versions"]["npgmv-robotics"] == npg.__version__
        and "numpy" in document["versions"]
    )
    # the metrics computed again from the file equal the printed ones, every key and digit
    assert saved_metrics(path) == [record]
    result = npg.load_run(path)
    assert isinstance(result, npg.SimulationResult)
    assert result.q.shape == (len(result.t), 2) and result.controller == "npgmv"
    err = np.column_stack([table.column(f"error.{n}").to_numpy() for n in names])
    np.testing.assert_array_equal(err, result.q_ref - result.q)
    assert np.sqrt(np.mean(err**2, axis=0)).tolist() == record["rms_error_rad"]


def test_load_run_returns_what_simulate_returned(tmp_path, capsys, setup_of):
    """The run is deterministic (no noise): the file's arrays equal a fresh run's bit for bit."""
    from npgmv_robotics.analysis.default_design import robust_default

    _, path = _run(tmp_path, "run.parquet", capsys)
    setup, _ = robust_default(setup_of("paper-two-link", "controller.horizon=2"))
    fresh = setup.run()
    saved = npg.load_run(path)
    for name in ("t", "q", "v", "q_ref", "tau", "tau_cmd"):
        np.testing.assert_array_equal(getattr(saved, name), getattr(fresh, name), err_msg=name)
    assert saved.ts == fresh.ts


def test_run_out_bag_reads_back_with_rosbags(tmp_path, capsys, setup_of):
    record, path = _run(tmp_path, "run.mcap", capsys)
    assert os.listdir(tmp_path) == ["run.mcap"]  # one MCAP file, no bag folder left
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with rosbag2.Reader(path) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics["/npgmv_n_2/measured"] == "sensor_msgs/msg/JointState"
        assert topics["/npgmv_n_2/reference"] == "sensor_msgs/msg/JointState"
        assert topics["/npgmv_n_2/command"] == "sensor_msgs/msg/JointState"
        measured = [
            store.deserialize_cdr(raw, con.msgtype)
            for con, _, raw in reader.messages()
            if con.topic == "/npgmv_n_2/measured"
        ]
    saved = npg.load_run(path)
    assert len(measured) == len(saved.t) == 1575
    names = setup_of("paper-two-link", "controller.horizon=2").robot.joint_names_v
    assert list(measured[0].name) == names
    np.testing.assert_array_equal(np.array([m.position for m in measured]), saved.q)
    np.testing.assert_array_equal(np.array([m.effort for m in measured]), saved.tau)
    stamp = measured[100].header.stamp
    assert stamp.sec + stamp.nanosec * 1e-9 == pytest.approx(saved.t[100], abs=1e-9)
    assert saved_metrics(path) == [record]


@pytest.mark.slow  # three runs of the paper's arm and a bag of them: about 2 s here
def test_compare_out_keeps_every_run_and_load_run_names_them(tmp_path, capsys):
    path = str(tmp_path / "cmp.mcap")
    argv = ["compare", "paper-two-link", "--horizons", "0", "2", "--json", "--quiet"]
    assert main([*argv, "--out", path]) == 0
    records = json.loads(capsys.readouterr().out)
    runs, _ = read_runs(path)
    assert [r.label for r in runs] == ["PD", "N = 0", "N = 2"]
    assert saved_metrics(path) == records
    with pytest.raises(BadArgument, match=r"holds 3 runs: name one of \['PD', 'N = 0', 'N = 2'\]"):
        npg.load_run(path)
    assert npg.load_run(path, "PD").controller == "pd"
    with pytest.raises(BadArgument, match="holds no run 'N = 5'"):
        npg.load_run(path, "N = 5")


@pytest.mark.slow  # three runs, a bag and a figure: about 2 s here
def test_plot_draws_saved_runs_on_the_same_axes_and_prints_their_metrics(tmp_path, capsys):
    record, one = _run(tmp_path, "one.parquet", capsys)
    two = str(tmp_path / "two.mcap")
    assert main(["compare", "paper-two-link", "--horizons", "0", "--quiet", "--out", two]) == 0
    capsys.readouterr()
    png = tmp_path / "fig.png"
    assert main(["plot", one, two, "--out", str(png), "--quiet"]) == 0
    table = capsys.readouterr().out
    assert "npgmv N=2 (one)" in table and "PD (two)" in table and "N = 0 (two)" in table
    assert f"{max(record['rms_error_rad']):10.3e}" in table
    assert png.stat().st_size > 20_000
    assert main(["plot", one, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["rms_error_rad"] == record["rms_error_rad"]


@pytest.mark.parametrize(
    "argv, said",
    [
        (["run", "paper-two-link", "--out", "{tmp}/x.csv"], "--out: '{tmp}/x.csv' must end in"),
        (["run", "paper-two-link", "--out", "{tmp}/no/x.parquet"], "does not exist"),
        (["compare", "paper-two-link", "--out", "{tmp}"], "is a directory"),
        (["plot", "{tmp}/missing.parquet"], "missing.parquet: No such file"),
        (["plot", "{tmp}/bad.parquet"], "is not a run saved by npgmv-robotics"),
        (["plot", "{tmp}/bad.mcap"], "is not a run saved by npgmv-robotics"),
    ],
)
def test_bad_run_files_are_one_line_before_any_work(tmp_path, capsys, argv, said):
    (tmp_path / "bad.parquet").write_text("not parquet")
    (tmp_path / "bad.mcap").write_text("not a bag")
    argv = [a.format(tmp=tmp_path) for a in argv]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert said.format(tmp=tmp_path) in captured.err and captured.out == ""
    assert "%" not in captured.err  # refused before the run: no progress line
    assert len(captured.err.strip().splitlines()) == 1


def test_out_without_the_bag_library_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rosbags", None)  # import rosbags fails
    assert main(["run", "paper-two-link", "--out", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err
    assert 'pip install "npgmv-robotics[runs]"' in err and "%" not in err


def test_save_runs_gives_prismatic_joints_their_units(tmp_path):
    T = 5
    result = npg.SimulationResult(
        "pd",
        0.01,
        np.arange(T) * 0.01,
        *(np.ones((T, 2)) * k for k in range(5)),
        np.zeros(T),
        0.1,
    )
    path = tmp_path / "p.parquet"
    save_runs(path, [SavedRun("PD", result)], ["shoulder", "telescope"], ["revolute", "prismatic"])
    schema = pq.read_schema(path)
    assert schema.field("q.telescope").metadata[b"unit"] == b"m"
    assert schema.field("tau.telescope").metadata[b"unit"] == b"N"
    assert schema.field("v.telescope").metadata[b"unit"] == b"m/s"
    assert schema.field("tau.shoulder").metadata[b"unit"] == "N·m".encode()
    assert joint_units("prismatic")["position"] == "m"
    back = npg.load_run(path)
    np.testing.assert_array_equal(back.tau_cmd, np.full((T, 2), 4.0))
    assert back.plant_time_s is None
    with pytest.raises(BadArgument, match="must end in .parquet, .mcap"):
        save_runs(tmp_path / "p.csv", [SavedRun("PD", result)], ["a", "b"], ["revolute"] * 2)


def test_load_run_is_public():
    assert "load_run" in npg.__all__ and npg.load_run.__module__ == "npgmv_robotics.loop.run_io"


@pytest.mark.parametrize("suffix", [".parquet", ".mcap"])
def test_the_estimate_and_the_horizon_are_saved_and_come_back(tmp_path, suffix):
    """A run with an estimate (NPGMV's q_hat, v_hat) beside one without (PD) in one file: each
    comes back as it was, the estimate bit for bit with its joints' units, None where there was
    none; the horizon too (`SimulationResult.horizon`)."""
    T, rng = 6, np.random.default_rng(0)
    arrays = [rng.normal(size=(T, 2)) for _ in range(5)]
    q_hat, v_hat = rng.normal(size=(T, 2)), rng.normal(size=(T, 2))
    npgmv = npg.SimulationResult(
        "npgmv", 0.01, np.arange(T) * 0.01, *arrays, np.zeros(T), 0.1, None, None, 7, q_hat, v_hat
    )
    pd = npg.SimulationResult("pd", 0.01, np.arange(T) * 0.01, *arrays, np.zeros(T), 0.1)
    path = tmp_path / f"e{suffix}"
    runs = [SavedRun("N = 7", npgmv), SavedRun("PD", pd)]
    save_runs(path, runs, ["shoulder", "telescope"], ["revolute", "prismatic"])
    back = npg.load_run(path, "N = 7")
    np.testing.assert_array_equal(back.q_hat, q_hat)
    np.testing.assert_array_equal(back.v_hat, v_hat)
    assert back.horizon == 7
    plain = npg.load_run(path, "PD")
    assert plain.q_hat is None and plain.v_hat is None and plain.horizon is None
    if suffix == ".parquet":
        schema = pq.read_schema(path)
        assert schema.field("q_hat.telescope").metadata[b"unit"] == b"m"
        assert schema.field("v_hat.shoulder").metadata[b"unit"] == b"rad/s"
    else:
        with rosbag2.Reader(path) as reader:
            topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics["/n_7/estimate"] == "sensor_msgs/msg/JointState"
        assert "/pd/estimate" not in topics


def test_a_saved_npgmv_run_keeps_its_kalman_estimate(tmp_path, capsys):
    """`run --out` of NPGMV: the file's q_hat is the filter's, close to q (noise-free run)."""
    record, path = _run(tmp_path, "run.parquet", capsys)
    saved = npg.load_run(path)
    assert saved.q_hat is not None and saved.q_hat.shape == saved.q.shape
    assert 0 < np.abs(saved.q_hat - saved.q).max() < 1e-5
    assert saved.horizon == record["horizon"] == 2
