"""Robust margins over an uncertainty set (issue 21, items 1-2: analysis/robust.py), checked
against the one-at-a-time margins of analysis/margins.py and against simulation."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from npgmv_robotics.analysis.closed_loop import _unchecked, robust_row, uncertainty_of
from npgmv_robotics.analysis.margins import analyze_poses, poses_to_analyze
from npgmv_robotics.analysis.robust import PAYLOAD_SHARE, UncertaintySet, moving_mass
from npgmv_robotics.errors import BadArgument, ConfigError
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller, plant_damping


def test_the_default_set_is_the_issues():
    config = load_config("arm", ["robot.model=panda"])
    setup = Setup.from_config(config)
    u = uncertainty_of(setup)
    assert u.delay_samples == 2
    assert u.mass_scale == (0.8, 1.25) and u.friction_scale == (0.5, 2.0)
    assert u.payload_kg == pytest.approx(PAYLOAD_SHARE * moving_mass(setup.robot))
    assert 15.0 < moving_mass(setup.robot) < 20.0  # panda's links, base excluded
    # every combination of the extremes: delays 0..2 x mass x payload x friction
    assert len(u.corners()) == 3 * 2 * 2 * 2
    assert len(UncertaintySet(1, (1.0, 1.0), 0.0, (1.0, 1.0)).corners()) == 2


@pytest.mark.parametrize(
    "override, key",
    [
        ("uncertainty.mass_scale=[1.1, 1.3]", "uncertainty.mass_scale"),
        ("uncertainty.mass_scale=[0.8]", "uncertainty.mass_scale"),
        ("uncertainty.friction_scale=[0.5, -2]", "uncertainty.friction_scale[1]"),
        ("uncertainty.delay_samples=-1", "uncertainty.delay_samples"),
        ("uncertainty.payload_kg=-0.5", "uncertainty.payload_kg"),
    ],
)
def test_a_bad_set_is_refused_naming_its_key(override, key):
    with pytest.raises(ConfigError) as caught:
        load_config("arm", [override])
    assert caught.value.field == key


def test_the_api_refuses_a_bad_set_naming_the_argument():
    with pytest.raises(BadArgument) as caught:
        UncertaintySet(2, (1.2, 1.3), 0.0, (0.5, 2.0))
    assert caught.value.argument == "mass_scale"


def _design(setup_of, *overrides: str, kind: str = "npgmv"):
    setup = setup_of("paper-two-link", *overrides)
    controller = build_controller(_unchecked(setup.config), setup.robot, kind)
    poses = poses_to_analyze(setup.plant_robot, setup.reference)
    return setup, controller, poses


def test_a_set_of_one_point_gives_the_nominal_margins(setup_of):
    """No uncertainty at all: the robust radius, delay margin and inertia margin are the
    nominal ones of analysis/margins.py, computed there one at a time."""
    setup, controller, poses = _design(setup_of)
    point = UncertaintySet(0, (1.0, 1.0), 0.0, (1.0, 1.0))
    from npgmv_robotics.analysis.robust import robust_margins

    robust = robust_margins(
        controller,
        setup.robot,
        poses,
        setup.reference.ts,
        plant_damping(setup.config, setup.robot),
        point,
    )
    nominal = analyze_poses(
        controller,
        setup.plant_robot,
        poses,
        setup.reference.ts,
        plant_damping(setup.config, setup.plant_robot),
    )
    assert robust.radius == pytest.approx(max(r.radius for r in nominal), rel=1e-12)
    assert robust.delay_margin == min(r.delay_margin for r in nominal)
    lo = max(r.inertia_margin[0] for r in nominal)
    hi = min(r.inertia_margin[1] for r in nominal)
    assert robust.inertia_margin[0] == pytest.approx(lo, rel=1e-2)
    assert robust.inertia_margin[1] == pytest.approx(hi, rel=1e-2)
    assert robust.inertia_margin_at_limit[0]  # 0.01 is the search limit, not the margin


def test_the_margins_together_are_smaller_than_one_at_a_time(setup_of):
    """paper-two-link's NPGMV holds 1 sample of delay and a mass range one at a time, but not 2
    samples with 0.8x mass: the robust radius is > 1, at that corner."""
    setup, controller, poses = _design(setup_of)
    row = robust_row(setup, controller, poses)
    assert not row["certified"] and row["radius"] > 1.05
    assert row["corner"]["extra_delay"] == 2 and row["corner"]["mass_scale"] == 0.8
    assert row["delay_margin"] == 0  # at the set's worst inertia (nominal: 1)
    assert row["inertia_margin"] is None  # unstable at the set's delay


@pytest.mark.slow  # two 10 s runs
def test_the_robust_verdict_holds_in_simulation_at_its_binding_corner(setup_of):
    """Computed torque on paper-two-link is certified for the default set and NPGMV is not
    (radius 1.16 at 2 samples and 0.8x mass): simulated there for 10 s, computed torque stays
    bounded and NPGMV does not."""
    corner = [
        "plant.delay=2",
        "controller.delay=0",
        "plant.mass_scale=0.8",
        "trajectory.settle_s=8",
        "controller.stability_check=off",
    ]
    ct_setup, ct, poses = _design(setup_of, kind="computed_torque")
    assert robust_row(ct_setup, ct, poses)["certified"]
    for kind, bounded in (("computed_torque", True), ("npgmv", False)):
        setup = Setup.from_config(load_config("paper-two-link", corner))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                result = setup.run(kind)
                error = np.abs(result.q_ref - result.q)
                ok = bool(np.all(np.isfinite(error)) and error.max() < 0.1)
            except Exception:  # the run stopped on a non-finite state
                ok = False
        assert ok == bounded, kind


def test_analyze_reports_the_robust_margins_in_json_and_the_table(capsys):
    from npgmv_robotics.app.cli import main

    assert main(["analyze", "paper-two-link", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["uncertainty"]["delay_samples"] == 2
    rows = {row["controller"]: row["robust"] for row in report["controllers"]}
    assert set(rows) == {"npgmv", "pd", "computed_torque"}
    assert rows["computed_torque"]["certified"] and not rows["npgmv"]["certified"]
    for row in rows.values():
        assert row["radius"] >= 0 and "corner_label" in row and "pose" in row
    assert main(["analyze", "paper-two-link"]) == 0
    table = " ".join(capsys.readouterr().out.split())  # wrapped at 100 columns: as prose
    assert "robust over the set: unmodelled delay 0-2 samples, mass x[0.8, 1.25]" in table
    assert "NOT certified: delay +2, mass x0.8" in table
    assert "[<= 0.01," in table  # a search limit is shown as one


def test_computed_torque_takes_the_weightings_torque_gains_in_its_own_units(setup_of):
    """With fc_scaling = "none" kp, kd are torque gains: computed torque gets the accelerations
    diag(H(q_ref))^-1 kp, kd, so that its stiffness at the reference pose is the same."""
    setup = setup_of("paper-two-link")
    assert setup.config.controller.fc_scaling == "none"
    ct = build_controller(setup.config, setup.robot, "computed_torque")
    H = setup.robot.mass_matrix(setup.robot.reference_pose())
    np.testing.assert_allclose(np.diag(ct.Kp) * np.diag(H), setup.config.controller.kp, rtol=1e-9)
