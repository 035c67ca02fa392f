"""Messages that misled or named the wrong thing (issue 26), one class per test: ruckig's failures
(result codes its Python enum does not know included) as one line naming the target or segment; a
URDF's non-finite or absurd numbers refused before Pinocchio and MuJoCo see them; a table as the
value of a key reaching that key's checker; no numpy warning from infinite limits."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from npgmv_robotics.app.cli import main
from npgmv_robotics.errors import BadArgument
from npgmv_robotics.loop.online_reference import OnlineReference, timed_targets_reference
from npgmv_robotics.loop.reference import (
    RUCKIG_MAX_DURATION_S,
    TrajectorySpec,
    generate_reference,
    ruckig_error_text,
)

REPO = Path(__file__).resolve().parents[1]
PROGRESS = re.compile(r"\[[#.]+\]\s+\d+%$")


def error_line(capsys, *args: str) -> tuple[int, str]:
    """(exit code, the one error line of stderr); fails on a traceback or more than one line."""
    code = main(list(args))
    err = capsys.readouterr().err
    lines = [
        line
        for line in err.strip().splitlines()
        if line.strip() and not PROGRESS.search(line.strip()) and "warning:" not in line
    ]
    assert "Traceback" not in err
    assert len(lines) == 1, err
    return code, lines[0]


# ----------------------------------------------------------------- ruckig's failures
@pytest.mark.parametrize(
    "target, expected",
    [
        # far beyond what ruckig plans in one motion: refused before ruckig is asked
        ("{t_s = 0.5, q = [1e4, 0.2]}", "moves joint joint1 by 10000"),
        ("{t_s = 0.5, q = [1e300, 0.2]}", "beyond ruckig's limit of 7600 s"),
        # a moving target: only the velocity bound is checked first
        ("{t_s = 0.5, q = [1e4, 0.2], v = [0.5, 0.5]}", "at least 1e+04 s"),
    ],
)
def test_a_retarget_ruckig_cannot_plan_is_one_line_naming_the_target(capsys, target, expected):
    """Was `internal error: ValueError: -101 is not a valid Result.` (exit 70)."""
    code, line = error_line(
        capsys, "run", "double_pendulum_continuous", "--set", f"trajectory.targets=[{target}]"
    )
    assert code == 2
    assert line.startswith("npgmv-robotics: error: trajectory.targets[0]: "), line
    assert expected in line and "not a valid Result" not in line


def test_ruckig_result_codes_its_enum_lacks_are_said_in_words():
    """Past the lower bound but beyond 7600 s: ruckig itself returns -101, which its Python
    module raises as a ValueError; that is said in words, on the target or the segment."""
    online = OnlineReference(
        [0.0, 0.0], 0.01, 1.0, max_velocity=1.0, max_acceleration=1.0, max_jerk=1.0
    )
    with pytest.raises(BadArgument) as info:
        online.retarget([7599.5, 0.0])  # lower bound 7599.5 s, ruckig's duration 7601.5 s
    assert info.value.argument == "q_target"
    assert "longer than ruckig's limit of 7600 s (ruckig result -101)" in str(info.value)
    assert online.target[0].tolist() == [0.0, 0.0]  # the plan is unchanged

    spec = TrajectorySpec([[0, 0], [7599.5, 0]], max_velocity=1, max_acceleration=1, max_jerk=1)
    with pytest.raises(BadArgument) as info:
        generate_reference(spec, 0.01)
    assert info.value.argument == "spec"
    assert "segment 0 -> 1" in str(info.value) and "ruckig result -101" in str(info.value)
    assert ruckig_error_text(ValueError("-104 is not a valid Result.")) == (
        "a limit is zero (ruckig result -104)"
    )


def test_the_duration_bound_is_checked_before_ruckig_for_every_limit():
    """Rest to rest, the acceleration and jerk limits bound the duration too (2 sqrt(d/a),
    (32 d/j)^(1/3)): a tiny acceleration limit is named, not a ruckig failure."""
    spec = TrajectorySpec([[0, 0], [1, 0]], max_velocity=1, max_acceleration=1e-9, max_jerk=1)
    with pytest.raises(BadArgument, match=r"^waypoints: segment 0 -> 1 moves joint 0 by 1 ") as e:
        generate_reference(spec, 0.01)
    t_min = float(re.search(r"at least (\S+) s", str(e.value)).group(1))
    assert t_min == pytest.approx(2 * np.sqrt(1 / 1e-9), rel=1e-3)
    assert t_min > RUCKIG_MAX_DURATION_S
    with pytest.raises(BadArgument, match=r"^targets\[0\]: the motion at t = 0.0000 s"):
        timed_targets_reference(
            [0.0, 0.0],
            [(0.0, [1.0, 0.0])],
            0.01,
            max_velocity=1.0,
            max_acceleration=1.0,
            max_jerk=1e-12,
        )


def test_limits_beyond_ruckig_are_refused_on_the_limit():
    for make in (
        lambda: TrajectorySpec([[0, 0], [1, 1]], max_velocity=1, max_acceleration=1e20, max_jerk=1),
        lambda: OnlineReference(
            [0.0], 0.01, 1.0, max_velocity=1.0, max_acceleration=1.0, max_jerk=1e20
        ),
    ):
        with pytest.raises(BadArgument, match=r"max_(acceleration|jerk): limits must be <= 1e\+12"):
            make()


# ----------------------------------------------------------------- a table as a key's value
@pytest.mark.parametrize(
    "body",
    [
        "targets = {t_s = 0.5, q = [0.1, 0.2]}",  # an inline table where a list was meant
        "[trajectory.targets]\nt_s = 0.5\nq = [0.1, 0.2]",  # a table where [[...]] was meant
    ],
)
def test_a_table_as_the_value_of_a_key_reaches_its_checker(capsys, tmp_path, body):
    """Was `trajectory.targets: unknown section`."""
    head = 'name = "x"\n[robot]\nmodel = "double_pendulum"\n'
    text = head + (body if body.startswith("[") else "[trajectory]\n" + body) + "\n"
    path = tmp_path / "targets.toml"
    path.write_text(text)
    code, line = error_line(capsys, "run", str(path))
    assert code == 2
    assert "error: trajectory.targets: must be a list of targets" in line, line
    assert "one target is a list of one" in line and "section" not in line


def test_a_list_of_tables_for_targets_runs(config_of, tmp_path):
    """`targets = [{...}]` in a file, `[[trajectory.targets]]` and --set give the same targets."""
    expected = [{"t_s": 0.5, "q": [0.1, 0.2]}]
    head = 'name = "x"\n[robot]\nmodel = "double_pendulum"\n'
    for body in (
        "[trajectory]\ntargets = [{t_s = 0.5, q = [0.1, 0.2]}]\n",
        "[[trajectory.targets]]\nt_s = 0.5\nq = [0.1, 0.2]\n",
    ):
        path = tmp_path / "t.toml"
        path.write_text(head + body)
        assert config_of(str(path)).trajectory.targets == expected
    over = config_of("paper-two-link", "trajectory.targets=[{t_s = 0.5, q = [0.1, 0.2]}]")
    assert over.trajectory.targets == expected
    section = config_of("paper-two-link", "trajectory={targets = [{t_s = 0.5, q = [0.1, 0.2]}]}")
    assert section.trajectory.targets == expected


@pytest.mark.parametrize(
    "setting, expected",
    [
        ("trajectory.targets.t_s=1", "trajectory.targets.t_s: trajectory.targets is a key"),
        ("nosuch.key=1", "nosuch.key: unknown section 'nosuch'"),
        ("controller.kp={a = 1}", "controller.kp: must be a number"),
        ("trajectory={bogus = 1}", "trajectory.bogus: unknown key"),
    ],
)
def test_a_key_under_a_key_or_a_section_is_named_as_such(capsys, setting, expected):
    code, line = error_line(capsys, "run", "paper-two-link", "--set", setting)
    assert code == 2 and f"error: {expected}" in line, line


# ----------------------------------------------------------------- infinite limits
@pytest.mark.parametrize("arm", ["double_pendulum_continuous", "kinova", "bravo7_no_ee"])
def test_continuous_joints_raise_no_numpy_warning(arm, capsys):
    """Was `RuntimeWarning: invalid value encountered in subtract` (inf - inf at the corners of
    unbounded joints' limits, analysis/margins.py) with the status ok."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        code = main(
            ["run", arm, "--set", "trajectory.dwell_s=0.1", "--set", "trajectory.settle_s=0"]
        )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "RuntimeWarning" not in captured.err
