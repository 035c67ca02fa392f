"""Reliability (reliability issue), one test per class of failure a hostile tester found: no hang,
no traceback, no silent nonsense, no lost output, messages that name what the user gave, any
file and encoding; and a property-based test over every scenario key and mutated URDFs."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path
from unittest import mock

import pytest

from npgmv_robotics.app.cli import main

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "npgmv_robotics.app.cli"]


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


PROGRESS = re.compile(r"\[[#.]+\]\s+\d+%$")


def messages(err: str) -> list[str]:
    """stderr without the progress bars."""
    return [
        line
        for line in err.strip().splitlines()
        if line.strip() and not PROGRESS.search(line.strip())
    ]


def one_error_line(err: str) -> str:
    lines = [line for line in messages(err) if "warning:" not in line]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# ----------------------------------------------------------------- 1. unbounded sizes
@pytest.mark.parametrize(
    "args, key",
    [
        (["run", "paper-two-link", "--set", "controller.horizon=1000000000"], "controller.horizon"),
        (["run", "paper-two-link", "--set", "controller.horizon=5000"], "controller.horizon"),
        (
            [
                "run",
                "paper-two-link",
                "--set",
                "controller.kp=[2000.0, 1000.0]",
                "--set",
                "controller.horizon=2000",
            ],
            "controller.horizon",
        ),
        (["run", "paper-two-link", "--set", "plant.delay=1000000000"], "plant.delay"),
        (["run", "paper-two-link", "--set", "controller.delay=1000000000"], "controller.delay"),
        (["run", "paper-two-link", "--set", "plant.substeps=1000000000"], "plant.substeps"),
        (["compare", "paper-two-link", "--horizons", "100000"], "--horizons"),
        (["run", "paper-two-link", "--set", "trajectory.settle_s=1e6"], "trajectory"),
        (
            ["run", "arm", "--set", "robot.model=ur5", "--set", "trajectory.dwell_s=1e6"],
            "trajectory",
        ),
    ],
)
def test_unbounded_sizes_are_refused_at_once_with_the_estimate_and_the_limit(
    args, key, capsys, monkeypatch
):
    """At once: before the design is built, before a sample runs, and before anything sized by
    the bad value is allocated (a traced peak of 64 MB, where the values asked for need GBs)."""
    from npgmv_robotics.law.npgmv import NPGMV
    from npgmv_robotics.loop.simulate import ClosedLoop

    main(["run", "paper-two-link", "--set", "controller.horizon=1000000000"])  # imports done
    capsys.readouterr()
    monkeypatch.setattr(NPGMV, "__init__", lambda *a, **k: pytest.fail("a design was built"))
    monkeypatch.setattr(ClosedLoop, "__init__", lambda *a, **k: pytest.fail("a run started"))
    tracemalloc.start()
    try:
        code, out, err = run_cli(capsys, *args)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert code == 2 and out == ""
    line = one_error_line(err)
    assert f"error: {key}" in line and "limit" in line, line
    assert peak < 64e6, f"{peak / 1e6:.0f} MB allocated before the refusal"


def test_a_long_run_is_announced():
    import warnings

    from npgmv_robotics.errors import Notice
    from npgmv_robotics.scenario.budget import warn_if_long
    from npgmv_robotics.scenario.schema import load_config

    config = load_config("paper-two-link", ["controller.ts=1e-5"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        estimate = warn_if_long(config, 2, 3_600_000)  # 36 s at 10 us: an hour-long reference
    assert estimate > 60 and any(
        issubclass(w.category, Notice) and "this will take about" in str(w.message) for w in caught
    )


# ----------------------------------------------------------------- 2. tracebacks
@pytest.mark.parametrize(
    "setting, key",
    [
        ("controller.ts=1e308", "controller.ts"),
        ("controller.bandwidth_rad_s=1e308", "controller.bandwidth_rad_s"),
        ("controller.lam=1e308", "controller.lam"),
        ("weighting.A=[[1e300]]", "weighting.A"),
    ],
)
def test_extreme_values_are_refused_not_crashed_on(setting, key, capsys):
    code, _, err = run_cli(capsys, "run", "paper-two-link", "--set", setting)
    assert code == 2 and f"error: {key}" in one_error_line(err)


def test_an_unwritable_plot_format_is_refused_before_the_run(capsys, monkeypatch):
    from npgmv_robotics.scenario import setup as scenario

    monkeypatch.setattr(scenario.Setup, "run", lambda *a, **k: pytest.fail("the run started"))
    for bad, message in (
        ("out.xyz", "must end in"),
        ("out", "must end in"),
        ("", "is empty"),
        ("/nonexistent/dir/out.png", "does not exist"),
        (str(REPO), "directory"),
    ):
        code, out, err = run_cli(capsys, "run", "paper-two-link", "--plot", bad)
        assert code == 2 and out == "" and message in one_error_line(err), (bad, err)


@pytest.mark.slow  # a subprocess run, interrupted
@pytest.mark.parametrize(
    "sig, code, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "interrupted")]
)
def test_signals_end_in_one_line_and_leave_no_partial_file(sig, code, word, tmp_path):
    png = tmp_path / "run.png"
    proc = subprocess.Popen(
        [*CLI, "run", "paper-two-link", "--set", "trajectory.settle_s=60", "--plot", str(png)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    first = proc.stderr.readline()  # the run has started (its first progress line): the
    while first and "%" not in first:  # handlers are installed and the figure is not written
        first = proc.stderr.readline()
    time.sleep(0.5)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    err = first + err
    assert proc.returncode == code, err
    lines = [line for line in messages(err) if "warning" not in line and "will take" not in line]
    assert lines == [f"npgmv-robotics: {word}" + (" (terminated)" if code == 143 else "")], err
    assert "Traceback" not in err and list(tmp_path.iterdir()) == []


def test_what_urdfdom_prints_is_folded_into_the_one_line(tmp_path):
    urdf = tmp_path / "nolimit.urdf"
    urdf.write_text(
        '<robot name="nolim"><link name="b"/><joint name="j" type="revolute">'
        '<parent link="b"/><child link="l"/><axis xyz="0 0 1"/></joint><link name="l">'
        '<inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" '
        'ixz="0" iyz="0"/></inertial></link></robot>'
    )
    proc = subprocess.run([*CLI, "run", str(urdf)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "robot.urdf" in proc.stderr and "does not specify limits" in proc.stderr


# ----------------------------------------------------------------- 3. silent nonsense
@pytest.mark.parametrize(
    "setting, key",
    [
        ("weighting.A=[[]]", "weighting.A"),
        ("robot.locked_joints=['universe']", "robot.locked_joints"),
        ("controller.damping=0.7", "controller.damping"),
    ],
)
def test_settings_that_would_do_nothing_are_refused(setting, key, capsys):
    scenario = "arm" if "locked" in setting else "paper-two-link"
    args = ["run", scenario, "--set", setting] + (
        ["--set", "robot.model=panda"] if scenario == "arm" else []
    )
    code, _, err = run_cli(capsys, *args)
    assert code == 2 and f"error: {key}" in one_error_line(err)


@pytest.mark.parametrize(
    "settings, status",
    [
        (["plant.tau_limit=1e-6"], {"diverged", "saturated"}),
        (["controller.rho=1e12"], {"diverged"}),
        (
            ["controller.type=pd", "controller.kp=1e9", "controller.stability_check=warn"],
            {"diverged", "saturated"},
        ),
        pytest.param(  # the delayed PD loop runs its whole reference (seconds)
            ["controller.type=pd", "plant.delay=50", "controller.stability_check=warn"],
            {"diverged", "saturated"},
            marks=pytest.mark.slow,
        ),
    ],
)
def test_a_failed_run_is_said_in_a_word(settings, status, capsys):
    args = ["run", "paper-two-link", "--json"]
    for s in settings:
        args += ["--set", s]
    code, out, err = run_cli(capsys, *args)
    record = json.loads(out)
    assert code == 0 and record["status"] in status and record["cause"]
    assert f"{record['status']}:" in err


def test_a_payload_the_plant_cannot_hold_is_warned_and_the_run_flagged(capsys):
    code, out, err = run_cli(
        capsys,
        "run",
        str(REPO / "urdf" / "rrp_arm.urdf"),
        "--set",
        "plant.payload_kg=100",
        "--set",
        "controller.stability_check=warn",
        "--json",
    )
    assert "with the plant's model error cannot hold its reference pose" in err
    if code == 0:
        assert json.loads(out)["status"] != "ok"
    else:
        assert code == 1 and json.loads(out)["status"] == "stopped"


# ----------------------------------------------------------------- 4. output
@pytest.mark.slow  # two subprocess runs
def test_two_runs_writing_the_same_plot_leave_one_whole_png(tmp_path):
    import matplotlib.image

    png = tmp_path / "same.png"
    procs = [
        subprocess.Popen(
            [*CLI, "run", "paper-two-link", "--plot", str(png), "--quiet"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    for p in procs:
        assert p.wait(timeout=120) == 0
    image = matplotlib.image.imread(png)
    assert image.ndim == 3 and image.shape[0] > 100
    assert sorted(f.name for f in tmp_path.iterdir()) == ["same.png"]  # no temporary left


def test_a_failed_write_names_the_file_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    import errno

    from npgmv_robotics.app import outputs

    def full(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(outputs.os, "replace", full)
    target = tmp_path / "run.png"
    code, out, err = run_cli(capsys, "run", "paper-two-link", "--plot", str(target))
    assert code == 2 and str(target) in one_error_line(err) and "No space left" in err
    assert list(tmp_path.iterdir()) == []


def test_wrote_file_is_said(tmp_path, capsys):
    target = tmp_path / "run.png"
    code, _, err = run_cli(capsys, "run", "paper-two-link", "--plot", str(target))
    assert code == 0 and f"wrote {target}" in err and target.stat().st_size > 10_000


# ----------------------------------------------------------------- 5. the right blame
@pytest.mark.parametrize(
    "setting, key",
    [
        ("controller.kp=1e308", "controller.kp"),
        ("controller.kd=1e308", "controller.kd"),
        ("weighting.D=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]", "weighting.D"),
    ],
)
def test_messages_blame_the_key_the_user_set(setting, key, capsys):
    args = ["run", "paper-two-link", "--set", setting]
    if setting.startswith("weighting.D"):
        args += [
            "--set",
            "weighting.A=[[0.0, 0.0], [0.0, 0.0]]",
            "--set",
            "weighting.B=[[1.0, 0.0], [0.0, 1.0]]",
            "--set",
            "weighting.C=[[-1.0, 0.0], [0.0, -1.0]]",
        ]
    code, _, err = run_cli(capsys, *args)
    assert code == 2 and f"error: {key}" in one_error_line(err)


# ----------------------------------------------------------------- 6. files and encodings
@pytest.mark.slow  # a subprocess run
def test_utf8_with_a_bom_under_the_c_locale(tmp_path):
    scenario = tmp_path / "bom.toml"
    scenario.write_bytes(
        '\ufeffname = "Zürich arm: ρ"\n[robot]\nurdf = "'.encode("utf-8")
        + str(REPO / "urdf" / "rrp_arm.urdf").encode()
        + b'"\n'
    )
    env = {**os.environ, "LC_ALL": "C", "LANG": "C", "PYTHONUTF8": "0"}
    proc = subprocess.run(
        [*CLI, "run", str(scenario), "--json", "--quiet"], capture_output=True, text=True, env=env
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["status"] == "ok"


def test_a_directory_and_odd_paths(tmp_path, capsys):
    code, _, err = run_cli(capsys, "run", str(tmp_path))
    assert code == 2 and "is a directory" in one_error_line(err)
    odd = tmp_path / "it's a \"quoted\\path"
    odd.mkdir()
    urdf = odd / "arm.urdf"
    urdf.write_text((REPO / "urdf" / "rrp_arm.urdf").read_text())
    code, out, err = run_cli(capsys, "run", str(urdf), "--json", "--quiet")
    assert code == 0 and json.loads(out)["status"] == "ok", err


def test_a_huge_value_is_not_echoed_whole(capsys):
    code, _, err = run_cli(capsys, "run", "paper-two-link", "--set", "name=" + "x" * 10_000_000)
    assert code == 2 and len(one_error_line(err)) < 300


# ----------------------------------------------------------------- property-based
hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from npgmv_robotics.scenario.schema import SCHEMA  # noqa: E402

KEYS = [
    f"{s}.{k}" if s else k
    for s, keys in SCHEMA.items()
    for k in keys
    if f"{s}.{k}"
    not in ("robot.urdf", "robot.model", "robot.package_dirs", "trajectory.file", "plant.engine")
]
LITERALS = st.one_of(
    st.integers(-(10**12), 10**12).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(
        lambda x: (
            "nan"
            if math.isnan(x)
            else ("inf" if x == math.inf else "-inf" if x == -math.inf else repr(x))
        )
    ),
    st.sampled_from(
        [
            "true",
            "false",
            "''",
            "'x'",
            "[]",
            "[[]]",
            "[1.0]",
            "[1.0, 2.0]",
            "[[1.0, 0.0], [0.0, 1.0]]",
            "[[0.5]]",
            "0",
            "1e308",
            "-1",
            "1e-300",
            "'error'",
            "'warn'",
            "'off'",
            "'pd'",
            "'computed_torque'",
            "'inertia'",
            "[0.0, 0.0, -9.81]",
            "{a = 1}",
        ]
    ),
    st.text(max_size=20).map(lambda t: json.dumps(t)),
)
EXAMPLES = int(os.environ.get("NPGMV_HYPOTHESIS_EXAMPLES", "25"))


def check_outcome(code: int, out: str, err: str) -> None:
    assert code in (0, 1, 2), (code, err)
    assert "Traceback" not in err
    errors = [
        line
        for line in messages(err)
        if "warning:" not in line and ("error:" in line or "stopped" in line)
    ]
    assert all(line.startswith("npgmv-robotics: ") for line in messages(err)), err
    assert len(errors) <= 1, err
    if code == 0 and out.strip():
        record = json.loads(out)
        for value in record.get("rms_error_rad", []) + [record.get("max_error_rad", 0.0)]:
            assert value is None or math.isfinite(value)


@pytest.mark.slow  # property-based: EXAMPLES runs
@settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(key=st.sampled_from(KEYS), literal=LITERALS)
def test_any_value_for_any_key_gets_a_clean_outcome(key, literal, capsys):
    # a run of hours is a valid outcome (announced); here the budget's time limit is lowered so
    # that such a draw (trajectory.settle_s = 7113) ends at once, refused in one line
    with mock.patch("npgmv_robotics.scenario.budget.TIME_LIMIT_S", 20.0):
        code, out, err = run_cli(
            capsys,
            "run",
            "paper-two-link",
            "--set",
            "trajectory.settle_s=0",
            "--set",
            f"{key}={literal}",
            "--json",
            "--quiet",
        )
    check_outcome(code, out, err)


URDF_TEXT = (REPO / "urdf" / "rrp_arm.urdf").read_text()
MUTATIONS = st.sampled_from(
    [
        ('effort="60"', 'effort="-1"'),
        ('lower="-2.9"', 'lower="3.5"'),
        ('mass value="2.0"', 'mass value="-2"'),
        ('mass value="1.5"', 'mass value="0"'),
        ('ixx="0.002"', 'ixx="-0.002"'),
        ('type="prismatic"', 'type="floating"'),
        ('type="revolute"', 'type="planar"'),
        ('type="revolute"', 'type="continuous"'),
        ('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>'),
        ('<parent link="turret"/>', '<parent link="nowhere"/>'),
        ("</robot>", ""),
        ('izz="0.02"', 'izz="1e300"'),
        ('velocity="2.0"', 'velocity="0"'),
        ('ixx="0.01"', 'ixx="nan"'),
        ("<inertial>", "<inertial><mass value='1'/>"),
    ]
)


@pytest.mark.slow  # property-based: EXAMPLES runs
@settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(mutations=st.lists(MUTATIONS, min_size=1, max_size=3))
def test_mutated_urdfs_get_a_clean_outcome(mutations, tmp_path_factory, capsys):
    text = URDF_TEXT
    for old, new in mutations:
        text = text.replace(old, new, 1)
    path = tmp_path_factory.mktemp("urdf") / "mutated.urdf"
    path.write_text(text)
    code, out, err = run_cli(
        capsys,
        "run",
        str(path),
        "--set",
        "trajectory.dwell_s=0.1",
        "--set",
        "trajectory.settle_s=0",
        "--json",
        "--quiet",
    )
    check_outcome(code, out, err)
    assert "controller.Fc" not in err
