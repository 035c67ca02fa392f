"""The plant interface and the URDF's joint friction (plants issue): the rk4 plant integrates
damping and Coulomb friction implicitly and stays stable where the continuous system is; the loop
applies saturation, delay and noise the same way to any plant; the controller's W_1k models the
URDF damping, and on an arm with heavy damping and a light wrist (urdf/damped_arm.urdf) that is
worth more than 5x in tracking, on both plants, which agree to 10 %."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from npgmv_robotics.arm.robot import Robot
from npgmv_robotics.errors import BadArgument, Notice
from npgmv_robotics.loop.simulate import LoopOptions, simulate
from npgmv_robotics.plants.base import Plant
from npgmv_robotics.plants.rk4 import RK4Plant
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller

REPO = Path(__file__).resolve().parents[1]
DAMPED_ARM = REPO / "urdf" / "damped_arm.urdf"
TS = 0.002


def spinning_link(tmp_path: Path, izz: float, damping: float = 0.0, friction: float = 0.0) -> Robot:
    """One link spinning about a vertical axis through its centre of mass (no gravity torque);
    izz is the joint's inertia (kg·m²)."""
    path = tmp_path / "spin.urdf"
    path.write_text(f"""<robot name="spin"><link name="base"/>
  <joint name="j" type="revolute"><parent link="base"/><child link="l"/><axis xyz="0 0 1"/>
    <limit lower="-100" upper="100" effort="10" velocity="10"/>
    <dynamics damping="{damping}" friction="{friction}"/></joint>
  <link name="l"><inertial><mass value="1"/>
    <inertia ixx="{izz}" iyy="{izz}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial></link>
</robot>""")
    return Robot.from_urdf(path)


def push(plant: Plant, tau: float, seconds: float) -> np.ndarray:
    """Velocities after each sample of a constant torque from rest."""
    plant.reset(np.zeros(1), np.zeros(1))
    v = []
    for _ in range(round(seconds / TS)):
        plant.apply(np.array([tau]), TS)
        v.append(plant.state()[1][0])
    return np.array(v)


def test_moderate_damping_follows_the_exponential(tmp_path):
    # b h / I = 0.01 per substep: v(t) = tau/b (1 - exp(-b t / I))
    b, inertia, tau = 5.0, 1.0, 2.0
    v = push(RK4Plant(spinning_link(tmp_path, inertia, damping=b)), tau, 1.0)
    t = TS * np.arange(1, v.size + 1)
    exact = tau / b * (1.0 - np.exp(-b * t / inertia))
    assert np.max(np.abs(v - exact)) < 0.01 * tau / b


def test_stiff_damping_settles_instead_of_blowing_up(tmp_path):
    # the wrist: b = 1 N·m·s/rad on I = 1e-4 kg·m² (b/I = 1e4 1/s) at 2 substeps,
    # b h / I = 10; explicit RK4 is unstable beyond b h / I = 2.8
    v = push(RK4Plant(spinning_link(tmp_path, 1e-4, damping=1.0)), 0.5, 0.05)
    assert np.all(np.isfinite(v))
    np.testing.assert_allclose(v[5:], 0.5 / 1.0, rtol=1e-9)  # the terminal speed tau/b
    assert np.all(v <= 0.5 + 1e-12)  # monotone: no overshoot of the terminal speed


def test_coulomb_friction_holds_below_and_slides_above_its_level(tmp_path):
    robot = spinning_link(tmp_path, 0.01, friction=0.5)
    plant = RK4Plant(robot)
    push(plant, 0.4, 1.0)  # below F_c: held (exactly: tests/test_friction_reference.py)
    assert abs(plant.state()[0][0]) < 2e-3
    v = push(plant, 1.0, 0.5)  # above: accelerates at (tau - F_c) / I = 50 rad/s^2
    np.testing.assert_allclose(np.diff(v[10:]) / TS, 50.0, rtol=1e-3)


def test_urdf_friction_off_and_added_friction(tmp_path):
    robot = spinning_link(tmp_path, 1.0, damping=5.0)
    assert np.all(RK4Plant(robot, urdf_friction=False).viscous == 0.0)
    assert RK4Plant(robot, viscous_friction=1.0).viscous[0] == 6.0
    v = push(RK4Plant(robot, urdf_friction=False), 1.0, 0.1)
    np.testing.assert_allclose(v[-1], 0.1, rtol=1e-9)  # no damping: v = tau t / I


def test_rk4_plant_refuses_bad_input_in_one_line(tmp_path):
    plant = RK4Plant(spinning_link(tmp_path, 1.0))
    with pytest.raises(BadArgument, match=r"^tau: must have shape \(1,\)"):
        plant.apply(np.zeros(2), TS)
    with pytest.raises(BadArgument, match="^tau: contains NaN"):
        plant.apply(np.array([np.nan]), TS)
    with pytest.raises(BadArgument, match="^viscous_friction: must be finite and >= 0"):
        RK4Plant(plant.robot, viscous_friction=-1.0)
    with pytest.raises(BadArgument, match="^substeps: must be an integer >= 1, got 0"):
        RK4Plant(plant.robot, substeps=0)
    with pytest.raises(BadArgument, match="^duration: must be > 0 s and finite, got 0.0"):
        plant.apply(np.zeros(1), 0.0)


class RecordingPlant:
    """A user's plant: wraps the rk4 plant and records what the loop gives it."""

    def __init__(self, inner: Plant) -> None:
        self.inner, self.applied, self.durations = inner, [], []

    def reset(self, q0, v0):
        self.inner.reset(q0, v0)

    def measure(self):
        return self.inner.measure()

    def apply(self, tau, duration):
        self.applied.append(np.array(tau))
        self.durations.append(duration)
        self.inner.apply(tau, duration)

    def state(self):
        return self.inner.state()


class Chirp:
    """Commands known in advance (large, so that the loop's saturation shows)."""

    name, preview_samples = "chirp", 0

    def __init__(self):
        self.measured = []

    def reset(self):
        self.measured.clear()

    def step(self, q, preview):
        self.measured.append(np.array(q))
        return np.array([50.0 * np.sin(0.05 * preview.index), -80.0])


def test_the_loop_applies_saturation_delay_and_noise_to_any_plant():
    setup = Setup.from_config(load_config("paper-two-link"))
    user = RecordingPlant(RK4Plant(setup.plant_robot))
    options = LoopOptions(
        tau_limit=np.array([30.0, 60.0]), actuation_delay=3, meas_noise_std=1e-3, seed=7
    )
    controller = Chirp()
    result = simulate(user, controller, setup.reference, options)
    applied = np.array(user.applied)
    T = setup.reference.n_samples
    assert applied.shape == (T, 2) and np.allclose(user.durations, setup.reference.ts)
    commanded = np.array([[50.0 * np.sin(0.05 * i), -80.0] for i in range(T)])
    expected = np.clip(commanded, [-30.0, -60.0], [30.0, 60.0])
    np.testing.assert_array_equal(applied[:3], 0.0)  # 3 samples in the actuator
    np.testing.assert_array_equal(applied[3:], expected[:-3])  # saturated, then delayed
    np.testing.assert_array_equal(result.tau, applied)
    noise = np.array(controller.measured) - result.q
    assert 0.8e-3 < noise.std() < 1.2e-3 and abs(noise.mean()) < 2e-4
    again = Chirp()
    simulate(RecordingPlant(RK4Plant(setup.plant_robot)), again, setup.reference, options)
    np.testing.assert_array_equal(again.measured, controller.measured)  # seeded


def test_the_loop_refuses_a_plant_of_the_wrong_size():
    setup = Setup.from_config(load_config("paper-two-link"))

    class Wrong(RecordingPlant):
        def measure(self):
            return np.zeros(3)

    with pytest.raises(ValueError, match=r"measure\(\) returned shape \(3,\)"):
        simulate(
            Wrong(setup.plant),
            build_controller(setup.config, setup.robot),
            setup.reference,
            setup.loop,
        )


def rms(result) -> np.ndarray:
    return np.sqrt(np.mean((result.q_ref - result.q) ** 2, axis=0))


def damped_run(*overrides: str):
    setup = Setup.from_config(load_config(str(DAMPED_ARM), list(overrides)))
    result = setup.run()
    for signal in (result.q, result.v, result.tau, result.tau_cmd):
        assert np.all(np.isfinite(signal))
    return setup, result


@pytest.mark.slow  # two runs of the damped arm
def test_damped_arm_model_friction_tracks_5x_better():
    setup, modelled = damped_run()
    wrist = setup.robot.joint_names_v.index("wrist_roll")
    H = setup.robot.mass_matrix(setup.robot.reference_pose())
    assert setup.robot.damping[wrist] / H[wrist, wrist] > 5e3  # the light, heavily damped wrist
    _, unmodelled = damped_run("controller.model_friction=false")
    assert rms(modelled).max() < 0.01
    assert rms(unmodelled).max() > 5 * rms(modelled).max(), (rms(unmodelled), rms(modelled))


@pytest.mark.slow  # MuJoCo and the rk4 plant
def test_damped_arm_rk4_and_mujoco_agree_to_10_percent():
    pytest.importorskip("mujoco")
    _, rk4 = damped_run()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _, mj = damped_run("plant.engine=mujoco")
    np.testing.assert_allclose(rms(mj), rms(rk4), rtol=0.10)
    notices = " ".join(str(w.message) for w in caught if issubclass(w.category, Notice))
    assert "wrist_roll" in notices  # MuJoCo's explicit RK4 needed more substeps, and said so
    _, implicit = damped_run("plant.engine=mujoco", "plant.mujoco_integrator=implicitfast")
    np.testing.assert_allclose(rms(implicit), rms(rk4), rtol=0.10)


@pytest.mark.slow  # runs at several substep counts
def test_stiff_wrist_rk4_plant_is_converged_at_two_substeps():
    _, two = damped_run()
    _, sixteen = damped_run("plant.substeps=16")
    assert np.abs(two.q - sixteen.q).max() < 1e-3 * np.abs(two.q - two.q[0]).max()


def test_unmodelled_coulomb_friction_and_missing_damping_are_said(tmp_path):
    with warnings.catch_warnings():  # the URDF's Coulomb friction is modelled: nothing to say
        warnings.simplefilter("error", Notice)
        Setup.from_config(load_config(str(DAMPED_ARM)))
    with pytest.warns(Notice, match="Coulomb joint friction .* does not model"):
        Setup.from_config(load_config(str(DAMPED_ARM), ["controller.model_friction=false"]))
    with pytest.warns(Notice, match=r"Coulomb joint friction \(up to 0.3 N·m"):
        Setup.from_config(load_config(str(DAMPED_ARM), ["plant.coulomb_friction=0.3"]))
    with pytest.warns(Notice, match="plant.urdf_friction"):
        Setup.from_config(load_config(str(DAMPED_ARM), ["plant.urdf_friction=false"]))


def test_sampled_data_w1k_predicts_the_velocity_after_one_sample():
    """W_1k with damping is the held acceleration that gives the plant's velocity after one
    sample under a held torque (checked against the rk4 plant at 200 substeps); the continuous
    formula H^-1 (tau - n - B_v v) is far off on the stiff wrist (b Ts / I = 20)."""
    from npgmv_robotics.arm.plant_input import ManipulatorInput

    robot = Robot.from_urdf(DAMPED_ARM)
    n = robot.nv
    W = ManipulatorInput(robot, slice(0, n), slice(n, 2 * n), robot.damping, TS, horizon=10)
    assert W.exact_damping and W.input_coupling is not None
    rng = np.random.default_rng(4)
    theta = robot.coordinates(robot.reference_pose())
    v, tau = 0.05 * rng.standard_normal(n), 0.3 * rng.standard_normal(n)
    plant = RK4Plant(robot, substeps=200, urdf_friction=False, viscous_friction=robot.damping)
    plant.reset(theta, v)
    plant.apply(tau, TS)
    v_next = plant.state()[1]
    G, w = W.affine_at(np.concatenate([theta, v]))
    np.testing.assert_allclose(
        v + TS * (G @ tau + w), v_next, rtol=0, atol=1e-3 * np.abs(v_next - v).max()
    )
    q = robot.configuration(theta)
    continuous = np.linalg.solve(robot.mass_matrix(q), tau - robot.nle(q, v) - robot.damping * v)
    assert np.abs(v + TS * continuous - v_next).max() > 0.5 * np.abs(v_next - v).max()
    H_d, bias = W.inverse_affine_at(np.concatenate([theta, v]))
    np.testing.assert_allclose(H_d @ (G @ tau + w) + bias, tau, atol=1e-10)


def test_absurd_substeps_are_refused_by_the_rk4_plant_itself():
    """RK4Plant(substeps=10**9).apply would run for days: the plant refuses it at construction
    (the scenario's budget is not the only bound)."""
    from npgmv_robotics.plants.base import MAX_SUBSTEPS

    robot = Robot.from_urdf(DAMPED_ARM)
    for value in (10**9, MAX_SUBSTEPS + 1):
        with pytest.raises(BadArgument, match=rf"^substeps: {value} .*limit is {MAX_SUBSTEPS}$"):
            RK4Plant(robot, substeps=value)
    plant = RK4Plant(robot, substeps=MAX_SUBSTEPS)
    assert plant.substeps_for(TS) == MAX_SUBSTEPS


@pytest.mark.parametrize(
    "value",
    [np.array([1 + 1j, 0j]), np.array([True, False]), np.array(["1", "2"]), [[1.0], [2.0, 3.0]]],
)
def test_torques_and_frictions_that_are_not_real_numbers_are_refused(value):
    """A complex torque was applied as its real part (NumPy's ComplexWarning), a bool one as 0/1."""
    robot = Robot.from_urdf(DAMPED_ARM)
    plant = RK4Plant(robot)
    with pytest.raises(BadArgument, match=r"^tau: must be real numbers, got "):
        plant.apply(np.resize(value, robot.nv) if isinstance(value, np.ndarray) else value, TS)
    with pytest.raises(BadArgument, match=r"^viscous_friction: must be real numbers"):
        RK4Plant(robot, viscous_friction=value)
    pytest.importorskip("mujoco")
    from npgmv_robotics.plants.mujoco import MuJoCoPlant

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Notice)
        mj = MuJoCoPlant(robot, integrator="euler")
    with pytest.raises(BadArgument, match=r"^tau: must be real numbers, got "):
        mj.apply(np.resize(value, robot.nv) if isinstance(value, np.ndarray) else value, TS)


@pytest.mark.parametrize("duration", [np.array([0.002j]), "2 ms", np.nan, -0.002, 0.0])
def test_a_duration_that_is_not_a_positive_number_of_seconds_is_one_line(duration):
    """RK4Plant passed a complex duration on to Pinocchio, whose type error is many lines
    (found by the API fuzz at 3000 examples); both simulated plants check it alike
    (plants.base.checked_duration)."""
    from pathlib import Path

    import npgmv_robotics as npg

    arm = npg.Robot.load(str(Path(npg.__file__).parent / "data" / "urdf" / "two_link_planar.urdf"))
    plants = [npg.RK4Plant(arm)]
    try:
        plants.append(npg.MuJoCoPlant(arm))
    except ImportError:
        pass
    for plant in plants:
        with pytest.raises(ValueError, match=r"^duration: must be ") as info:
            plant.apply(np.zeros(2), duration)
        assert "\n" not in str(info.value)
