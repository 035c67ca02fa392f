"""Closed-loop margins (margins issue), validated against simulation rather than against
themselves: over 48 designs on 3 arms (the paper's two-link arm, panda, and urdf/light_tip_arm.urdf
with light distal links and a large inertia ratio), unmodelled actuation delays of 0 to 8
samples, plant mass scale 0.5 to 2, rho from 1e-3 to 1, N in {0, 1, 5, 10}, PD and NPGMV,
"predicted stable" must match "the simulated run stays bounded" for at least 95 % of the designs
(every mismatch is printed); on 5 designs the predicted delay margin is within one sample of the
one found by simulation. Also: the CLI `analyze`, and `run` refusing a design predicted
unstable."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from npgmv_robotics.analysis.closed_loop import analyze
from npgmv_robotics.analysis.margins import PlantModel, closed_loop, poses_to_analyze
from npgmv_robotics.app.cli import main
from npgmv_robotics.errors import RunStopped
from npgmv_robotics.law import compiled
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller

REPO = Path(__file__).resolve().parents[1]
SHORT = ["trajectory.amplitude=0.1", "trajectory.dwell_s=0.2", "trajectory.settle_s=0.6"]
ARMS = {
    "two_link": ("paper-two-link", ["trajectory.settle_s=0.6"]),
    "panda": ("arm", ["robot.model=panda", *SHORT]),
    "light_tip": (str(REPO / "urdf" / "light_tip_arm.urdf"), SHORT),
}
# (controller, N, rho, unmodelled delay in samples, plant mass scale)
DESIGNS = [
    ("pd", None, None, 0, 1.0),
    ("pd", None, None, 1, 1.0),
    ("pd", None, None, 2, 0.5),
    ("pd", None, None, 0, 2.0),
    ("npgmv", 0, 1.0, 0, 1.0),
    ("npgmv", 1, 1.0, 1, 1.0),
    ("npgmv", 5, 1.0, 2, 1.0),
    ("npgmv", 10, 1.0, 3, 1.0),
    ("npgmv", 10, 0.1, 0, 0.5),
    ("npgmv", 10, 0.01, 1, 2.0),
    ("npgmv", 5, 0.001, 0, 1.0),
    ("npgmv", 1, 0.001, 1, 1.0),
    ("npgmv", 10, 1.0, 8, 1.0),
    ("npgmv", 0, 0.1, 4, 0.7),
    ("npgmv", 5, 0.01, 0, 1.5),
    ("npgmv", 10, 0.001, 0, 2.0),
]


def design_config(arm: str, kind: str, N, rho, delay: int, mass: float, extra=()):
    scenario, overrides = ARMS[arm]
    over = [
        *overrides,
        *extra,
        f"controller.type={kind}",
        f"plant.delay={delay}",
        "controller.delay=0",
        f"plant.mass_scale={mass}",
        "controller.stability_check=off",
    ]
    if kind == "npgmv":
        over += [f"controller.horizon={N}", f"controller.rho={rho}"]
    return load_config(scenario, over)


def predicted_radius(setup: Setup) -> float:
    """The worst pole radius over the poses along the reference (no limit corners: the run does
    not visit them)."""
    poses = poses_to_analyze(setup.plant_robot, setup.reference, corners=0)
    report = analyze(setup, (setup.config.get("controller.type"),), margins=False, poses=poses)
    return report["controllers"][0]["worst_radius"]


def simulated_bounded(setup: Setup) -> tuple[bool, str]:
    """The run along the reference stays bounded: it finishes, and over its last 0.3 s (the
    hold at the final reference pose) the arm is at rest, moving less than 0.01 rad peak to peak
    (a steady offset under model error is bounded; a limit cycle or a divergence is not), with
    the torque not stuck at the limit."""
    try:
        result = setup.run()
    except RunStopped as exc:
        return False, f"stopped: {exc}"
    tail = int(0.3 / result.ts)
    q = result.q[-tail:]
    swing = float(np.max(q.max(axis=0) - q.min(axis=0)))
    limit = np.broadcast_to(setup.loop.tau_limit, result.tau.shape[1:])
    saturated = np.mean(np.abs(result.tau_cmd[-tail:]) >= limit * (1 - 1e-9))
    return bool(swing < 0.01 and saturated < 0.2), (
        f"final swing {swing:.3g} rad, {saturated:.0%} saturated"
    )


@pytest.mark.slow  # 48 closed-loop runs
def test_predicted_stability_matches_simulation_on_48_designs():
    rows, mismatches = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for arm in ARMS:
            for design in DESIGNS:
                setup = Setup.from_config(design_config(arm, *design))
                radius = predicted_radius(setup)
                bounded, how = simulated_bounded(setup)
                rows.append((arm, design, radius, bounded))
                if (radius < 1.0) != bounded:
                    mismatches.append(
                        f"{arm} {design}: predicted radius {radius:.4f}, simulation {how}"
                    )
    for line in mismatches:
        print("mismatch:", line)
    stable = sum(r[2] < 1.0 for r in rows)
    print(f"{len(rows)} designs, {stable} predicted stable, {len(mismatches)} mismatches")
    assert len(rows) == 48 and 8 <= stable <= 40  # both outcomes are well represented
    assert len(mismatches) <= 0.05 * len(rows)


def simulated_delay_margin(arm: str, design, extra, max_delay: int = 12) -> int:
    """The largest unmodelled delay for which the run stays bounded, every smaller one too."""
    kind, N, rho, _, mass = design
    margin = -1
    for d in range(max_delay + 1):
        setup = Setup.from_config(design_config(arm, kind, N, rho, d, mass, extra))
        if not simulated_bounded(setup)[0]:
            break
        margin = d
    return margin


LOW_BANDWIDTH = ("controller.kp=200.0", "controller.kd=30.0")


@pytest.mark.slow  # closed-loop runs at growing delays
@pytest.mark.parametrize(
    "arm, design, extra",
    [
        ("two_link", ("npgmv", 10, 1.0, 0, 1.0), ()),
        ("two_link", ("npgmv", 10, 1.0, 0, 1.0), LOW_BANDWIDTH),
        ("two_link", ("computed_torque", None, None, 0, 1.0), ()),
        ("panda", ("npgmv", 10, 1.0, 0, 1.0), ()),
        ("light_tip", ("npgmv", 5, 1.0, 0, 1.0), LOW_BANDWIDTH),
    ],
)
def test_delay_margin_within_one_sample_of_simulation(arm, design, extra):
    setup = Setup.from_config(design_config(arm, *design, extra))
    poses = poses_to_analyze(setup.plant_robot, setup.reference, corners=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        row = analyze(setup, (design[0],), poses=poses)["controllers"][0]
        found = simulated_delay_margin(arm, design, extra)
    print(
        f"{arm} {design} {extra}: predicted delay margin {row['delay_margin']}, simulated {found}"
    )
    assert row["delay_margin"] is not None and abs(row["delay_margin"] - found) <= 1


def test_closed_loop_of_a_double_integrator_with_pd_matches_the_textbook():
    """An independent check of the assembly: a unit-inertia joint with PD, no delay, has the
    closed-loop polynomial z^2 (1 + ...) of the ZOH double integrator fed back through
    tau = -(Kp + Kd/Ts) q + (Kd/Ts) q(t-1); its eigenvalues are the roots of that polynomial."""
    from npgmv_robotics.arm.baselines import PDController

    ts, kp, kd = 0.01, 40.0, 6.0
    plant = PlantModel(np.eye(1), np.zeros((1, 1)), np.zeros(1), ts)
    A = closed_loop(plant, PDController(kp * np.eye(1), kd * np.eye(1), ts).linearised(np.zeros(1)))
    # q(t+1) = 2 q(t) - q(t-1) + ts^2/2 (tau(t) + tau(t-1)) for the ZOH double integrator
    # tau(t) = -a q(t) + c q(t-1), a = kp + kd/ts, c = kd/ts: characteristic polynomial in z
    a, c, h = kp + kd / ts, kd / ts, ts**2 / 2
    poly = np.polyadd(np.polymul([1, -2, 1], [1, 0]), np.polymul([h, h], [a, -c]))
    expected = np.roots(poly)
    got = np.linalg.eigvals(A)
    # the controller's state e(t-1) duplicates what the plant state already holds: an extra
    # eigenvalue at 0 beside the three roots
    got = np.sort(np.abs(got))[-3:]
    np.testing.assert_allclose(got, np.sort(np.abs(expected)), rtol=1e-9)
    assert A.shape == (3, 3) or np.sort(np.abs(np.linalg.eigvals(A)))[0] < 1e-9


@pytest.mark.slow  # margins of three designs
def test_analyze_paper_two_link_json_reports_all_three_controllers(capsys, tmp_path):
    png = tmp_path / "margins.png"
    assert main(["analyze", "paper-two-link", "--json", "--plot", str(png)]) == 0
    report = json.loads(capsys.readouterr().out)
    rows = {r["controller"]: r for r in report["controllers"]}
    assert set(rows) == {"npgmv", "pd", "computed_torque"}
    for row in rows.values():
        assert 0 < row["worst_radius"] < 1 and row["stable"]
        assert isinstance(row["delay_margin"], int) and row["delay_margin"] >= 0
        lo, hi = row["inertia_margin"]
        assert lo < 1 < hi
        assert len(row["per_pose"]) == len(report["poses"]) >= 9
    assert rows["npgmv"]["horizon"] == 10 and rows["npgmv"]["delay_margin"] == 1
    # which path the online step takes (docs/theory.md, "The online step")
    assert rows["npgmv"]["solve_path"] == (
        "structured: 2 triangular systems of size 11, one back-substitution, in the compiled kernel"
        if compiled.available()
        else "structured: one triangular system of size 22"
    )
    assert rows["npgmv"]["fused_channels"] == 2 and rows["pd"]["solve_path"] is None
    assert png.stat().st_size > 20_000


def test_run_refuses_a_design_predicted_unstable_in_one_line(capsys):
    args = [
        "run",
        "paper-two-link",
        "--set",
        "plant.delay=2",
        "--set",
        "controller.delay=0",
        "--json",
    ]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "predicted unstable" in err[0] and "joint" in err[0]
    assert main(args + ["--set", "controller.stability_check=warn"]) == 0
    captured = capsys.readouterr()
    assert (
        "predicted unstable" in captured.err and json.loads(captured.out)["controller"] == "npgmv"
    )


def test_run_refuses_pd_on_the_light_tip_arm_naming_the_tip_joints(capsys):
    urdf = str(REPO / "urdf" / "light_tip_arm.urdf")
    assert main(["run", urdf, "--set", "controller.type=pd", "--json"]) == 2
    err = capsys.readouterr().err
    assert "pd: the closed loop is predicted unstable" in err and "j5" in err
    setup = Setup.from_config(
        load_config(urdf, ["controller.type=pd", "controller.stability_check=off"])
    )
    assert not simulated_bounded(setup)[0]  # and it is


def test_the_linearised_npgmv_step_is_the_step():
    """The linearised controller reproduces the nonlinear step for small deviations at a pose
    (to second order): it is the loop that runs."""
    setup = Setup.from_config(load_config("arm", ["robot.model=panda"]))
    controller = build_controller(setup.config, setup.robot)
    q_star = setup.robot.coordinates(setup.robot.reference_pose())
    lin = controller.linearised(q_star)
    from npgmv_robotics.loop.interfaces import Preview

    L = controller.preview_samples
    preview = Preview(0, 0.0, np.tile(q_star, (L + 1, 1)), np.zeros(7), np.zeros(7))
    controller.reset()
    tau_star = controller.step(q_star, preview)
    rng = np.random.default_rng(0)
    dq = 1e-5 * rng.standard_normal(7)
    controller.reset()
    controller.step(q_star, preview)  # start at rest at the pose, then a perturbed sample
    tau = controller.step(q_star + dq, Preview(1, 0.002, preview.q, preview.v, preview.a))
    controller.reset()
    controller.step(q_star, preview)
    tau_rest = controller.step(q_star, Preview(1, 0.002, preview.q, preview.v, preview.a))
    x0 = np.zeros(lin.A.shape[0])  # the controller state after one sample at rest: the pose
    np.testing.assert_allclose(
        tau - tau_rest, lin.C @ x0 + lin.D @ dq, rtol=1e-4, atol=1e-6 * np.abs(lin.D @ dq).max()
    )
    np.testing.assert_allclose(tau_rest, tau_star, rtol=1e-9, atol=1e-9)
