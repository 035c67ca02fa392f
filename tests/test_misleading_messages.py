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
from npgmv_robotics.errors import BadArgument, ConfigError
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
        ("controller=3", "controller: is a section: write [controller]"),
    ],
)
def test_a_key_under_a_key_or_a_section_is_named_as_such(capsys, setting, expected):
    code, line = error_line(capsys, "run", "paper-two-link", "--set", setting)
    assert code == 2 and f"error: {expected}" in line, line


def test_a_section_written_as_an_array_of_tables_is_named_as_a_section(capsys, tmp_path):
    """Was `controller: unknown key (expected one of: name, description)`."""
    path = tmp_path / "s.toml"
    path.write_text('name = "x"\n[robot]\nmodel = "double_pendulum"\n[[controller]]\nhorizon = 3\n')
    code, line = error_line(capsys, "run", str(path))
    assert code == 2
    assert "error: controller: is a section" in line and "list of tables" in line, line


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


# ----------------------------------------------------------------- a URDF's numbers
TWO_LINK = (REPO / "urdf" / "two_link_planar.urdf").read_text()
INERTIA2 = 'ixx="0.001" ixy="0" ixz="0" iyy="0.25" iyz="0" izz="0.25"'
INERTIAL2 = '<origin xyz="0.6 0 0" rpy="0 0 0"/>\n      <mass value="2.0"/>'
JOINT2 = '<origin xyz="1.0 0 0" rpy="0 0 0"/>'
LIMIT2 = '<limit lower="-3.14159" upper="3.14159" effort="10000" velocity="10"/>\n  </joint>\n\n  <link name="link2">'
URDF_NUMBERS = {
    # (old, new) in two_link_planar.urdf -> the start of the message after "robot.urdf: "
    "inertia 1e20": (
        (INERTIA2, 'ixx="1e20" ixy="0" ixz="0" iyy="1e20" iyz="0" izz="1e20"'),
        "link 'link2': <inertial> <inertia ixx> = '1e20': 1e+20 is beyond the bound",
    ),
    "mass 1e20": (('<mass value="2.0"/>', '<mass value="1e20"/>'), "link 'link2': <inertial>"),
    "origin 1e6 m": ((JOINT2, '<origin xyz="1e6 0 0" rpy="0 0 0"/>'), "joint 'joint2': <origin"),
    "origin nan": ((JOINT2, '<origin xyz="nan 0 0" rpy="0 0 0"/>'), "joint 'joint2': <origin"),
    "inertial origin nan (was: mass 0)": (
        (INERTIAL2, INERTIAL2.replace('xyz="0.6 0 0"', 'xyz="nan 0 0"')),
        "link 'link2': <inertial> <origin xyz> = 'nan 0 0' is not finite",
    ),
    "visual origin nan (was: ran, a 'printed' notice)": (
        (
            '<origin xyz="0.6 0 0" rpy="0 1.5707963267948966 0"/>',
            '<origin xyz="nan 0 0" rpy="0 1.5707963267948966 0"/>',
        ),
        "link 'link2': <visual> <origin xyz> = 'nan 0 0' is not finite",
    ),
    "rpy 1e20": (
        (JOINT2, '<origin xyz="1.0 0 0" rpy="1e20 0 0"/>'),
        "joint 'joint2': <origin rpy>",
    ),
    "rpy of 2 numbers": ((JOINT2, '<origin xyz="1.0 0 0" rpy="0 0"/>'), "joint 'joint2': <origin"),
    "axis 0 0 0 (was: H(q) has a diagonal entry 0)": (
        ('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>'),
        "joint 'joint1': <axis xyz> = '0 0 0' has norm 0",
    ),
    "limit upper 1e20": (('upper="3.14159"', 'upper="1e20"'), "joint 'joint1': <limit upper>"),
    "velocity 1e300": (('velocity="10"', 'velocity="1e300"'), "joint 'joint1': <limit velocity>"),
    "effort -1": (('effort="10000"', 'effort="-1"'), "joint 'joint1': <limit effort> = '-1'"),
    "damping 1e20": (
        (LIMIT2, LIMIT2.replace("\n  </joint>", '\n    <dynamics damping="1e20"/>\n  </joint>')),
        "joint 'joint2': <dynamics damping> = '1e20'",
    ),
    "colour nan (was: ran, a 'printed' notice)": (
        ('<color rgba="0.6 0.6 0.6 1.0"/>', '<color rgba="nan 0.6 0.6 1.0"/>'),
        "material 'grey': <color rgba> = 'nan 0.6 0.6 1.0' is not finite",
    ),
    "friction not a number": (
        (LIMIT2, LIMIT2.replace("\n  </joint>", '\n    <dynamics friction="lots"/>\n  </joint>')),
        "joint 'joint2': <dynamics friction> = 'lots' is not a number",
    ),
}


@pytest.mark.parametrize("case", list(URDF_NUMBERS))
def test_absurd_urdf_numbers_are_refused_in_one_line_naming_the_element(case, capsys, tmp_path):
    """Was `zero-size array to reduction operation maximum` (exit 70), a misleading message
    (Theorem 4.1's pole radius inf, mass 0, H(q)'s zero diagonal) or a run."""
    (old, new), expected = URDF_NUMBERS[case]
    assert TWO_LINK.count(old) >= 1
    path = tmp_path / "arm.urdf"
    path.write_text(TWO_LINK.replace(old, new, 1))
    code, line = error_line(capsys, "run", str(path))
    assert code == 2
    assert line.startswith(f"npgmv-robotics: error: robot.urdf: {expected}"), line


def test_pinocchio_and_mujoco_never_see_an_absurd_number(tmp_path, monkeypatch):
    from npgmv_robotics.arm import robot as robot_module

    monkeypatch.setattr(
        robot_module.pin, "buildModelFromXML", lambda *a: pytest.fail("Pinocchio read it")
    )
    path = tmp_path / "arm.urdf"
    path.write_text(TWO_LINK.replace(JOINT2, '<origin xyz="0 0 inf" rpy="0 0 0"/>'))
    with pytest.raises(BadArgument, match=r"^joint 'joint2': <origin xyz> = '0 0 inf' is not"):
        robot_module.Robot.from_urdf(path)


def test_the_bounds_themselves_run_cleanly(tmp_path, capsys):
    """At the bounds (origins 1e3 m, masses 1e6 kg, inertias 1e6 kg m^2 together) the run ends
    with a verdict, not an exception: the numerics hold there."""
    text = re.sub(r'<mass value="[^"]*"', '<mass value="1e6"', TWO_LINK)
    text = re.sub(r'i(xx|yy|zz)="[^"]*"', lambda m: f'i{m.group(1)}="1e6"', text)
    text = text.replace(JOINT2, '<origin xyz="1e3 0 0" rpy="1e3 0 0"/>')
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    code = main(["run", str(path), "--set", "trajectory.dwell_s=0.1", "--json", "--quiet"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "internal error" not in captured.err


def test_an_empty_reachable_subspace_is_said_not_reduced(paper_setup):
    """Theorem 4.1's check on a model whose H(q)^-1 vanishes (an inertia of 1e20, set on the
    Pinocchio model directly, past the URDF's checks): one line saying what is empty."""
    import pinocchio as pin

    from npgmv_robotics.arm.robot import Robot
    from npgmv_robotics.scenario.setup import build_controller

    model = pin.Model(paper_setup.robot.model)
    for j in (1, 2):
        inertia = model.inertias[j]
        model.inertias[j] = pin.Inertia(inertia.mass, inertia.lever, 1e20 * np.eye(3))
    with pytest.raises(ConfigError, match="^controller: .* has no state to check"):
        build_controller(paper_setup.config, Robot(model), "npgmv", 10)


@pytest.mark.parametrize(
    "args, expected",
    [
        (
            ["arm", "--set", 'robot.model="ur5"', "--set", "trajectory.velocity_scale=1e-9"],
            "trajectory.velocity_scale: the default reference moves joint shoulder_pan_joint",
        ),
        (["tiny-velocity"], "trajectory: the default reference moves joint joint1 by 0.3"),
    ],
)
def test_a_default_reference_ruckig_cannot_plan_names_its_cause(args, expected, capsys, tmp_path):
    """Not `trajectory.waypoints` (there is no file): the scale, or the URDF's velocity limit."""
    if args == ["tiny-velocity"]:
        path = tmp_path / "slow.urdf"
        path.write_text(TWO_LINK.replace('velocity="10"', 'velocity="1e-9"'))
        args = [str(path)]
    code, line = error_line(capsys, "run", *args)
    assert code == 2 and line.startswith(f"npgmv-robotics: error: {expected}"), line
    assert "ruckig's limit of 7600 s" in line
