"""The batched analysis (issue 22, target 2: analysis/stacked.py) against an independent
one-at-a-time reference: every closed loop built by `margins.closed_loop` from
`PlantModel.discrete` (scipy's expm), its poles from its own `np.linalg.eigvals` call, the delay
and inertia margins' searches written out again here as they were before the batching. The
radius and the margins must agree to round-off (1e-9) on several arms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from npgmv_robotics.analysis.closed_loop import _unchecked, analyze, uncertainty_of
from npgmv_robotics.analysis.margins import (
    ALPHA_RANGE,
    MAX_EXTRA_DELAY,
    PlantModel,
    SampledPlant,
    analyze_poses,
    closed_loop,
    delay_margin,
    inertia_edge,
    inertia_margin,
    poses_to_analyze,
)
from npgmv_robotics.analysis.robust import robust_margins
from npgmv_robotics.analysis.stacked import Loop, Loops, expm, solve_alone, together
from npgmv_robotics.scenario.setup import build_controller, plant_damping

_STABLE = 1.0 - 1e-9

# (scenario, overrides): the paper's arm as shipped (robust radius > 1: no robust inertia
# margin), with a tuned design (every margin defined), and a continuous-joint arm
ARMS = [
    ("paper-two-link", ()),
    ("paper-two-link-tuned", ()),
    ("arm", ("robot.model=double_pendulum_continuous",)),
]


# -- the reference: one loop at a time ------------------------------------------------------


def _radius(plant: PlantModel, lin, d: int = 0, alpha: float = 1.0) -> float:
    A = closed_loop(plant, lin, d, alpha)
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def _reference_delay_margin(stable) -> int | None:
    if not stable(0):
        return None
    good, d = 0, 1
    while True:
        if d >= MAX_EXTRA_DELAY:
            if stable(MAX_EXTRA_DELAY):
                return MAX_EXTRA_DELAY
            bad = MAX_EXTRA_DELAY
            break
        if not stable(d):
            bad = d
            break
        good, d = d, 2 * d
    while bad - good > 1:
        mid = (good + bad) // 2
        if stable(mid):
            good = mid
        else:
            bad = mid
    return good


def _reference_edge(stable, far: float, bisections: int) -> float:
    inside, step = 1.0, 2.0 if far > 1 else 0.5
    a = inside * step
    while a < far if far > 1 else a > far:
        if not stable(a):
            lo, hi = math.log(inside), math.log(a)
            for _ in range(bisections):
                mid = 0.5 * (lo + hi)
                if stable(math.exp(mid)):
                    lo = mid
                else:
                    hi = mid
            return math.exp(lo)
        inside, a = a, a * step
    return far if stable(far) else inside


def _reference_pose(plant: PlantModel, lin) -> tuple[float, int | None, tuple | None]:
    """(radius, delay margin, inertia margin) at one pose, one loop at a time."""
    radius = _radius(plant, lin)
    delay = _reference_delay_margin(lambda d: _radius(plant, lin, d) < _STABLE)

    def stable(a: float) -> bool:
        return _radius(plant, lin, 0, a) < _STABLE

    inertia = None
    if stable(1.0):
        inertia = (
            _reference_edge(stable, ALPHA_RANGE[0], 12),
            _reference_edge(stable, ALPHA_RANGE[1], 12),
        )
    return radius, delay, inertia


def _reference_robust(setup, controller, poses) -> tuple[float, int | None, tuple | None]:
    """(robust radius, delay margin, inertia margin) over the scenario's set, one loop at a
    time (the corners' plants as analysis/robust.py builds them)."""
    from npgmv_robotics.analysis.robust import _CornerPlants

    u = uncertainty_of(setup)
    damping = plant_damping(setup.config, setup.robot)
    if not np.any(damping):
        u = type(u)(u.delay_samples, u.mass_scale, u.payload_kg, (1.0, 1.0))
    plants_of = _CornerPlants(setup.robot, u, None, None)
    ts, delay0 = setup.reference.ts, setup.loop.actuation_delay
    worst, delays, unstable, lows, highs, inertia_unstable = 0.0, [], False, [], [], False
    for _, q in poses:
        lin = controller.linearised(q)
        at = plants_of.at_pose(np.asarray(q, float), ts, damping, delay0)
        plants = {k: PlantModel(p.H, p.dg_dq, p.damping, p.ts, p.delay) for k, p in at.items()}
        for c in u.corners():
            r = _radius(plants[(c.mass_scale, c.payload_kg, c.friction_scale)], lin, c.extra_delay)
            worst = max(worst, r)
            key = (c.mass_scale, c.payload_kg, c.friction_scale)
            if c.extra_delay == 0:
                if r >= _STABLE:
                    unstable = True
                else:
                    p = plants[key]
                    delays.append(
                        _reference_delay_margin(lambda d, p=p: _radius(p, lin, d) < _STABLE)
                    )
        for payload in dict.fromkeys((0.0, u.payload_kg)):
            for friction in u.frictions():
                p = plants[(1.0, payload, friction)]

                def stable(a: float, p=p) -> bool:
                    return all(
                        _radius(p, lin, d, a) < _STABLE for d in range(u.delay_samples, -1, -1)
                    )

                if not stable(1.0):
                    inertia_unstable = True
                    continue
                lows.append(_reference_edge(stable, ALPHA_RANGE[0], 8))
                highs.append(_reference_edge(stable, ALPHA_RANGE[1], 8))
    delay = None if unstable or not delays else min(delays)
    inertia = None if inertia_unstable else (max(lows), min(highs))
    return worst, delay, inertia


@pytest.fixture(scope="module", params=ARMS, ids=[a[0] + "".join(a[1]) for a in ARMS])
def arm(request, setup_of):
    name, overrides = request.param
    setup = setup_of(name, *overrides)
    controller = build_controller(_unchecked(setup.config), setup.robot, "npgmv")
    # a few poses of the analysis' kinds (along the reference, the reference pose, a corner)
    poses = poses_to_analyze(setup.robot, setup.reference, samples=1, corners=1)
    return setup, controller, poses


# -- the building blocks ---------------------------------------------------------------------


def test_the_stacked_expm_is_scipys_to_round_off():
    rng = np.random.default_rng(1)
    # norms from 1e-4 to about 30: the Taylor, every Padé degree and the squarings
    M = np.concatenate([rng.standard_normal((4, 9, 9)) * s for s in (1e-4, 0.01, 0.1, 0.5, 2, 10)])
    E = expm(M)
    for m, e in zip(M, E, strict=True):
        reference = scipy.linalg.expm(m)
        assert np.max(np.abs(e - reference)) <= 1e-12 * np.max(np.abs(reference))
    assert expm(np.zeros((0, 3, 3))).shape == (0, 3, 3)


def test_the_stacked_loops_are_closed_loop_s(arm):
    """Loops assembles, for every extra delay and alpha, the matrix `closed_loop` builds from
    the one-plant ZOH (scipy's expm)."""
    setup, controller, poses = arm
    damping = plant_damping(setup.config, setup.robot)
    loops, wanted = Loops(), []
    for _, q in poses:
        lin = controller.linearised(q)
        plant = SampledPlant.at_pose(setup.robot, q, setup.reference.ts, damping, 1)
        old = PlantModel(plant.H, plant.dg_dq, plant.damping, plant.ts, plant.delay)
        for d, alpha in [(0, 1.0), (0, 0.3), (2, 1.0), (3, 7.5)]:
            wanted.append((Loop(plant, lin, d, alpha), closed_loop(old, lin, d, alpha)))
    built = loops.matrices([loop for loop, _ in wanted])
    for A, (_, reference) in zip(built, wanted, strict=True):
        assert A.shape == reference.shape
        assert np.max(np.abs(A - reference)) <= 1e-12 * max(1.0, np.max(np.abs(reference)))
    radii = loops.radii([loop for loop, _ in wanted])
    for r, (_, reference) in zip(radii, wanted, strict=True):
        assert r == pytest.approx(np.max(np.abs(np.linalg.eigvals(reference))), abs=1e-9)


def test_a_loop_asked_twice_is_solved_once_and_forks_return_in_order():
    plant = SampledPlant(np.eye(1), np.zeros((1, 1)), np.ones(1), 0.01)
    from npgmv_robotics.arm.baselines import PDController

    lin = PDController(100 * np.eye(1), 10 * np.eye(1), 0.01).linearised(np.zeros(1))
    calls = []
    eigvals = np.linalg.eigvals

    def counted(a):
        calls.append(np.shape(a))
        return eigvals(a)

    def search(d):
        (r,) = yield [Loop(plant, lin, d)]
        (again,) = yield [Loop(plant, lin, d)]  # the same loop: no new eigenvalue problem
        return d, r == again

    np.linalg.eigvals = counted
    try:
        results = Loops().run(together([search(2), together([search(0), search(1)])]))
    finally:
        np.linalg.eigvals = eigvals
    assert results == [(2, True), [(0, True), (1, True)]]
    # one round: the three delays' loops, stacked by size (three sizes), then nothing new
    assert sorted(shape[0] for shape in calls) == [1, 1, 1]
    with pytest.raises(TypeError, match="asked for closed loops"):
        solve_alone(search(0))
    assert inertia_edge(lambda a: a < 3.0, 100.0) == pytest.approx(3.0, rel=1e-3)


# -- the analyses against the reference -------------------------------------------------------


def test_the_margins_at_each_pose_are_the_one_at_a_time_margins(arm):
    setup, controller, poses = arm
    damping = plant_damping(setup.config, setup.robot)
    delay = setup.loop.actuation_delay
    batched = analyze_poses(controller, setup.robot, poses, setup.reference.ts, damping, delay)
    for (_, q), result in zip(poses, batched, strict=True):
        lin = controller.linearised(q)
        plant = PlantModel.at_pose(setup.robot, q, setup.reference.ts, damping, delay)
        radius, delay_margin_, inertia = _reference_pose(plant, lin)
        assert result.radius == pytest.approx(radius, abs=1e-9)
        assert result.delay_margin == delay_margin_
        assert delay_margin(plant, lin) == delay_margin_  # the public one-plant form
        if inertia is None:
            assert result.inertia_margin is None
        else:
            assert result.inertia_margin == pytest.approx(inertia, rel=1e-9)
            assert inertia_margin(plant, lin) == pytest.approx(inertia, rel=1e-9)


def test_the_robust_margins_are_the_one_at_a_time_ones(arm):
    setup, controller, poses = arm
    radius, delay, inertia = _reference_robust(setup, controller, poses)
    batched = robust_margins(
        controller,
        setup.robot,
        poses,
        setup.reference.ts,
        plant_damping(setup.config, setup.robot),
        uncertainty_of(setup),
        plant_delay=setup.loop.actuation_delay,
    )
    assert batched.radius == pytest.approx(radius, abs=1e-9)
    assert batched.delay_margin == delay
    if inertia is None:
        assert batched.inertia_margin is None
    else:
        assert batched.inertia_margin == pytest.approx(inertia, rel=1e-9)


def test_analyze_runs_the_nominal_and_the_robust_searches_together(paper_setup):
    """One analysis: its margins equal the two analyses run apart (one Loops each)."""
    poses = poses_to_analyze(paper_setup.plant_robot, paper_setup.reference, samples=2, corners=1)
    row = analyze(paper_setup, ("npgmv",), poses=poses)["controllers"][0]
    controller = build_controller(_unchecked(paper_setup.config), paper_setup.robot, "npgmv")
    damping = plant_damping(paper_setup.config, paper_setup.plant_robot)
    apart = analyze_poses(
        controller,
        paper_setup.plant_robot,
        poses,
        paper_setup.reference.ts,
        damping,
        paper_setup.loop.actuation_delay,
    )
    assert row["worst_radius"] == pytest.approx(max(r.radius for r in apart), abs=1e-12)
    assert [p["delay_margin"] for p in row["per_pose"]] == [r.delay_margin for r in apart]
    robust = robust_margins(
        controller,
        paper_setup.robot,
        poses,
        paper_setup.reference.ts,
        plant_damping(paper_setup.config, paper_setup.robot),
        uncertainty_of(paper_setup),
        plant_delay=paper_setup.loop.actuation_delay,
    )
    assert row["robust"]["radius"] == pytest.approx(robust.radius, abs=1e-12)
    assert row["robust"]["delay_margin"] == robust.delay_margin
