"""Tests for npgmv_robotics.loop.online_reference: ruckig's per-cycle update as a retargetable reference."""

from __future__ import annotations

import tomllib
import tracemalloc

import numpy as np
import pytest

from npgmv_robotics.errors import BadArgument
from npgmv_robotics.loop.online_reference import (
    OnlineReference,
    TimedTarget,
    parse_targets,
    targets_setting,
    timed_targets_reference,
)
from npgmv_robotics.loop.reference import TrajectorySpec, generate_reference
from npgmv_robotics.loop.simulate import simulate
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller

TS = 0.002
VMAX, AMAX, JMAX = 3.0, 15.0, 150.0
LIMITS = {"max_velocity": VMAX, "max_acceleration": AMAX, "max_jerk": JMAX}
Q0 = np.zeros(2)
Q_UP = np.array([1.0471975512, 1.5707963268])  # the paper's first waypoint (60 deg, 90 deg)
Q_NEW = np.array([-0.5, 0.8])  # where the retarget sends it, mid-motion
T_RETARGET = 0.4  # s: joint 2 cruising at its velocity limit
K_RETARGET = round(T_RETARGET / TS)
LOWER, UPPER = np.array([-1.0, -1.0]), np.array([1.5, 2.0])
NAMES = ("joint1", "joint2")
L = 11  # the paper NPGMV's preview length


def _retargeted() -> OnlineReference:
    return timed_targets_reference(
        Q0,
        [(0.0, Q_UP), (T_RETARGET, Q_NEW)],
        TS,
        **LIMITS,
        position_limits=(LOWER, UPPER),
        joint_names=NAMES,
        settle_s=0.5,
    )


def _windows(ref, length: int = L) -> list[np.ndarray]:
    """Drive the reference as simulate() does, keeping a copy of every window."""
    out = []
    for i in range(ref.n_samples):
        ref.sample(i)
        out.append(ref.window(i, length).copy())
    return out


def _assert_kinematic_limits(ref) -> None:
    """Velocity, acceleration and jerk from finite differences of the sampled q (and of a for the jerk):
    a difference quotient is an average of the derivative, so it obeys the same bound."""
    q, v, a = ref.q, ref.v, ref.a
    rel = 1 + 1e-6
    assert np.abs(np.diff(q, axis=0) / TS).max() <= VMAX * rel
    assert np.abs(np.diff(q, 2, axis=0) / TS**2).max() <= AMAX * rel
    assert np.abs(np.diff(a, axis=0) / TS).max() <= JMAX * rel
    assert np.abs(np.diff(q, 3, axis=0) / TS**3).max() <= JMAX * rel
    assert np.abs(v).max() <= VMAX * rel and np.abs(a).max() <= AMAX * rel


# ------------------------------------------------------------------------------------- (1) no retarget
def test_without_retarget_it_is_the_offline_reference():
    spec = TrajectorySpec(np.vstack([Q0, Q_UP]), dwell_s=[0.0, 0.0], **LIMITS)
    offline = generate_reference(spec, TS, settle_s=0.5)
    online = timed_targets_reference(spec, [(0.0, Q_UP)], TS, settle_s=0.5)
    by_hand = OnlineReference(Q0, TS, offline.duration_s, **LIMITS)
    by_hand.retarget(Q_UP)  # at step 0, before the run
    for ref in (online, by_hand):
        assert ref.n_samples == offline.n_samples and ref.ts == offline.ts
        assert np.array_equal(ref.times, offline.times)
        windows = _windows(ref)
        for i in (
            0,
            1,
            100,
            offline.n_samples - 5,
            offline.n_samples - 1,
        ):  # windows run past the end
            np.testing.assert_allclose(windows[i], offline.window(i, L), rtol=0, atol=1e-9)
        for mine, theirs in ((ref.q, offline.q), (ref.v, offline.v), (ref.a, offline.a)):
            np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-9)
    assert max(np.abs(w - offline.window(i, L)).max() for i, w in enumerate(windows)) < 1e-9


# ------------------------------------------------------------------------------------- (2) the retarget
def test_a_retarget_mid_motion_stays_limited_and_reaches_the_new_target():
    ref = _retargeted()
    windows = _windows(ref)
    q, v, a = ref.q, ref.v, ref.a
    assert np.abs(v[K_RETARGET]).max() >= 0.99 * VMAX  # caught moving at speed
    _assert_kinematic_limits(ref)
    assert np.all(q >= LOWER) and np.all(q <= UPPER)
    np.testing.assert_allclose(q[-1], Q_NEW, atol=1e-9)
    np.testing.assert_allclose(v[-1], 0.0, atol=1e-9)
    assert ref.duration_s == pytest.approx(ref.rest_s + 0.5, abs=TS)
    # position, velocity and acceleration continue through the retarget (ruckig starts from the state)
    assert np.abs(np.diff(a[K_RETARGET - 1 : K_RETARGET + 2], axis=0)).max() <= JMAX * TS * (
        1 + 1e-6
    )
    # each window is the current plan: it predicts what is issued, except across the retarget, where it
    # changes (inherent: the new target was not known before)
    T = ref.n_samples
    for i, w in enumerate(windows):
        issued = q[np.minimum(np.arange(i, i + L + 1), T - 1)]
        if i < K_RETARGET < i + L:  # it shows a step after the retarget
            assert np.abs(w - issued).max() > 1e-8
        else:
            np.testing.assert_allclose(w, issued, rtol=0, atol=1e-12)
    change = np.abs(windows[K_RETARGET][:-1] - windows[K_RETARGET - 1][1:]).max()
    assert 1e-6 < change < 2 * JMAX * (L * TS) ** 3 / 6  # the plans share q, v, a at the retarget


def test_a_moving_target_is_passed_at_its_velocity_then_the_reference_brakes_inside_the_limits():
    ref = OnlineReference(
        Q0,
        TS,
        1.2,
        **LIMITS,
        position_limits=(-2.0, 2.0),
        targets=[{"t_s": 0.1, "q": [0.5, -0.3], "v": [1.0, -0.5]}],
    )
    windows = _windows(ref, 20)
    k = int(np.ceil(ref.arrival_s / TS))  # the first step at or after the arrival
    np.testing.assert_allclose(ref.v[k], [1.0, -0.5], atol=2e-3)
    np.testing.assert_allclose(ref.q[k], [0.5, -0.3], atol=1e-2)
    _assert_kinematic_limits(ref)
    assert np.abs(ref.v[-1]).max() < 1e-9 and ref.rest_s < ref.duration_s
    T = ref.n_samples
    for i, w in enumerate(windows):  # the brake is part of the plan the window shows
        if i >= 50:
            np.testing.assert_allclose(
                w, ref.q[np.minimum(np.arange(i, i + 21), T - 1)], atol=1e-12
            )
    # a moving target whose brake would leave the limits is refused, naming the joint; the plan goes on
    ref.reset()
    for i in range(60):
        ref.sample(i)
    before = ref.target
    with pytest.raises(BadArgument, match=r"refused.*position limits of joint 1") as err:
        ref.retarget([0.0, 1.9], [0.0, 3.0])
    assert "\n" not in str(err.value) and ref.target is before


def test_a_scheduled_target_whose_motion_leaves_the_limits_is_refused_when_built():
    # passing 1.0 at 3 rad/s, joint2 cannot brake before its limit at 1.1
    with pytest.raises(BadArgument, match=r"targets\[1\]: refused.*joint joint2") as err:
        timed_targets_reference(
            Q0,
            [(0.0, [0.0, 1.09]), (0.3, [0.0, 1.0], [0.0, 3.0])],
            TS,
            **LIMITS,
            position_limits=(-1.1, 1.1),
            joint_names=NAMES,
        )
    assert "\n" not in str(err.value)


def test_runs_restart_and_nothing_grows_per_cycle():
    ref = _retargeted()
    first = _windows(ref)
    q_first = ref.q
    second = _windows(ref)  # sample(0) started a new run
    assert all(np.array_equal(x, y) for x, y in zip(first, second))
    assert ref.q is not q_first and np.array_equal(ref.q, q_first)
    with pytest.raises(ValueError, match="only moves forward"):
        ref.sample(5)
    with pytest.raises(ValueError):
        ref.q[0, 0] = 1.0  # read-only
    ref.sample(0)
    ref.window(0, L)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for i in range(1, ref.n_samples):
        ref.sample(i)
        ref.window(i, L)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert grown < 20_000  # bytes: only the ruckig plan objects of the one retarget


# ------------------------------------------------------------------------------------- (3) the arm
@pytest.fixture(scope="module")
def paper():
    return Setup.from_config(load_config("paper-two-link"))


def test_the_paper_arm_tracks_the_new_target(paper):
    ref = timed_targets_reference(
        Q0,
        [(0.0, Q_UP), (T_RETARGET, Q_NEW)],
        TS,
        **LIMITS,
        position_limits=paper.robot.coordinate_limits(),
        joint_names=paper.robot.joint_names_v,
        settle_s=0.5,
    )
    controller = build_controller(paper.config, paper.robot)
    result = simulate(paper.plant, controller, ref, paper.loop)
    error = result.q - result.q_ref
    after = error[K_RETARGET:]
    assert np.abs(result.q[-1] - Q_NEW).max() < 1e-3
    assert np.abs(error[-1]).max() < 1e-3
    assert np.sqrt(np.mean(after**2)) < 0.05
    # Setup.run drives it too, and a second run (compare does that) is the same run
    setup = paper.replace(reference=ref)
    again = setup.run()
    np.testing.assert_array_equal(again.q, result.q)
    np.testing.assert_array_equal(again.q_ref, result.q_ref)


def test_a_retarget_made_while_simulate_runs(paper):
    """retarget() from the loop's progress hook (called after each step): a driver's way in."""
    ref = OnlineReference(
        Q0,
        TS,
        1.6,
        **LIMITS,
        position_limits=paper.robot.coordinate_limits(),
        targets=[(0.0, Q_UP)],
    )

    def hook(done: int, total: int) -> None:
        if done == K_RETARGET:  # step K_RETARGET - 1 has run: re-plan from its state
            ref.retarget(Q_NEW)

    result = simulate(
        paper.plant, build_controller(paper.config, paper.robot), ref, paper.loop, progress=hook
    )
    assert np.abs(result.q[-1] - Q_NEW).max() < 1e-3
    assert np.sqrt(np.mean((result.q - result.q_ref)[K_RETARGET:] ** 2)) < 0.05
    np.testing.assert_array_equal(ref.target[0], Q_NEW)


# ------------------------------------------------------------------------------------- (4) bad targets
@pytest.mark.parametrize(
    "targets, field, words",
    [
        ([(0.0, [0.1, 0.2, 0.3])], r"targets\[0\]", "has 3 values, expected 2"),
        (
            [{"t_s": 0.0, "q": [0.1, float("nan")]}],
            r"targets\[0\]\.q",
            "joint 1 is not finite",
        ),
        (
            [(0.0, [0.1, 0.2]), (0.5, [0.1, 2.5])],
            r"targets\[1\]",
            "joint2 is 2.5, outside",
        ),
        (
            [(0.0, [0.1, 0.2]), (9.0, [0.1, 0.2])],
            r"targets\[1\]",
            "after the end of the reference",
        ),
        (
            [(0.5, [0.1, 0.2]), (0.2, [0.1, 0.2])],
            r"targets\[1\]",
            "times must increase",
        ),
        ([{"t_s": 0.1, "q": [0.1, 0.2], "w": 1}], r"targets\[0\]\.w", "unknown key"),
        ([{"q": [0.1, 0.2]}], r"targets\[0\]\.t_s", "missing"),
        ([(-0.1, [0.1, 0.2])], r"targets\[0\]", ">= 0 s"),
        ([(0.1, [0.1, 0.2], [0.0, 4.0])], r"targets\[0\]", "beyond its velocity limit"),
        ([(True, [0.1, 0.2])], r"targets\[0\]", "a number"),
        ([(0.1, "up")], r"targets\[0\]\.q", "list of joint positions"),
        ([(0.1, [True, 0.2])], r"targets\[0\]\.q", "list of joint positions"),
        ([(0.1, [0.1, 0.2], [0.0, float("nan")])], r"targets\[0\]\.v", "not finite"),
        ([], r"targets", "empty"),
        ({"t_s": 0.1}, r"targets", "must be a list"),
    ],
)
def test_bad_targets_are_refused_in_one_line(targets, field, words):
    for build in (
        lambda: parse_targets(
            targets,
            2,
            position_limits=(LOWER, UPPER),
            joint_names=NAMES,
            max_velocity=VMAX,
            duration_s=2.0,
        ),
        lambda: timed_targets_reference(
            Q0,
            targets,
            TS,
            **LIMITS,
            position_limits=(LOWER, UPPER),
            joint_names=NAMES,
            duration_s=2.0,
        ),
    ):
        with pytest.raises(BadArgument, match=field) as err:
            build()
        assert words in str(err.value) and "\n" not in str(err.value)


def test_bad_retargets_are_refused_and_change_nothing():
    ref = OnlineReference(Q0, TS, 1.0, **LIMITS, position_limits=(LOWER, UPPER), joint_names=NAMES)
    for args, words in (
        (([0.1],), "q_target: has 1 values"),
        (([0.1, np.inf],), "not finite"),
        (([1.6, 0.0],), "joint1 is 1.6, outside"),
        (([0.1, 0.1], [4.0, 0]), "velocity limit"),
    ):
        with pytest.raises(BadArgument, match=words) as err:
            ref.retarget(*args)
        assert "\n" not in str(err.value)
    np.testing.assert_array_equal(ref.target[0], Q0)
    with pytest.raises(BadArgument, match="q_start"):
        OnlineReference([2.0, 0.0], TS, 1.0, **LIMITS, position_limits=(LOWER, UPPER))


def test_the_scenario_setting_in_both_spellings():
    text = """
    [trajectory]
    targets = [{t_s = 0.0, q = [1.0, 1.5]}, {t_s = 0.4, q = [-0.5, 0.8], v = [0.0, 0.0]}]
    [other]
    targets = [[0.0, [1.0, 1.5]], [0.4, [-0.5, 0.8]]]
    """
    data = tomllib.loads(text)
    plain = targets_setting("trajectory.targets", data["trajectory"]["targets"])
    assert plain == [
        {"t_s": 0.0, "q": [1.0, 1.5]},
        {"t_s": 0.4, "q": [-0.5, 0.8]},
    ]  # v = 0: at rest
    assert targets_setting("trajectory.targets", data["other"]["targets"]) == [
        {"t_s": 0.0, "q": [1.0, 1.5]},
        {"t_s": 0.4, "q": [-0.5, 0.8]},
    ]
    parsed = parse_targets(data["trajectory"]["targets"], 2)
    assert isinstance(parsed[1], TimedTarget) and parsed[1].v is None
    with pytest.raises(BadArgument, match=r"trajectory\.targets\[1\]\.q: has 3 values, expected 2"):
        targets_setting("trajectory.targets", [[0.0, [1.0, 1.5]], [0.4, [1.0, 1.0, 1.0]]])


def test_a_long_plan_is_checked_only_to_the_end_of_the_reference():
    """A 5000 s motion at Ts = 1 us on a 10 ms reference: its limit check samples the 1e4 steps
    the loop can see, not the 5e9 of the whole motion (which would not fit in memory)."""
    ref = OnlineReference(
        [0.0, 0.0],
        1e-6,
        0.01,
        max_velocity=1.0,
        max_acceleration=1.0,
        max_jerk=1.0,
        position_limits=([-1e4, -1e4], [1e4, 1e4]),
    )
    arrival = ref.retarget([5000.0, 0.0])
    assert arrival == pytest.approx(5002.0, rel=1e-6)
    ref.sample(ref.n_samples - 1)
    assert np.all(np.abs(ref.q) <= 1e4) and ref.q[-1, 0] > 0.0
