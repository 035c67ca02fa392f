"""Robustness (issue: model error, noise, saturation, the stability condition): offset-free
tracking with the disturbance model, the Kalman estimate beating the raw measurement, anti-windup
through a weighting that knows the torque limit, and Theorem 4.1's check."""

import warnings

import numpy as np
import pytest

from npgmv_robotics.errors import ConfigError, RunStopped
from npgmv_robotics.loop.interfaces import Preview
from npgmv_robotics.loop.simulate import LoopOptions, simulate
from npgmv_robotics.plants.rk4 import RK4Plant
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller

HOLD = ["trajectory.amplitude=0.01", "trajectory.settle_s=1.5"]


def test_payload_offset_vanishes_with_the_disturbance_model_only(setup_of):
    """Panda with an unmodelled 2 kg payload on its last link, holding a pose."""
    common = ["robot.model=panda", "plant.payload_kg=2.0", *HOLD]
    without = setup_of("arm", *common).run()
    with_model = setup_of("arm", *common, "estimator.disturbance_std=1.0").run()
    offset = lambda r: np.abs(r.q_ref[-1] - r.q[-1]).max()
    assert offset(without) > 1e-3  # the payload's weight needs an error to carry it
    assert offset(with_model) < 1e-8  # estimated as an input disturbance: offset-free


def test_model_error_lives_in_the_plant_only(setup_of):
    setup = setup_of("arm", "robot.model=panda", "plant.mass_scale=1.2", "plant.payload_kg=1.0")
    q = setup.robot.reference_pose()
    H_model, H_plant = setup.robot.mass_matrix(q), setup.plant_robot.mass_matrix(q)
    assert np.abs(H_plant - H_model).max() > 0.05 * np.abs(H_model).max()
    np.testing.assert_allclose(
        np.diag(setup_of("arm", "robot.model=panda").robot.mass_matrix(q)),
        np.diag(H_model),
    )


def test_friction_slows_a_free_joint(paper_setup):
    setup = paper_setup

    class Push:
        name, preview_samples = "push", 0

        def reset(self):
            pass

        def step(self, q, preview):
            return np.array([5.0, 0.0])

    free = simulate(setup.plant, Push(), setup.reference, setup.loop)
    rubbing = simulate(
        RK4Plant(
            setup.robot,
            viscous_friction=np.array([2.0, 0.0]),
            coulomb_friction=np.array([1.0, 0.0]),
        ),
        Push(),
        setup.reference,
        setup.loop,
    )
    travelled = lambda r: r.q[-1, 0] - r.q[0, 0]
    assert 0 < travelled(rubbing) < 0.7 * travelled(free)


def test_kalman_estimate_is_closer_than_the_noisy_measurement(setup_of):
    sigma = 1e-3
    setup = setup_of(
        "paper-two-link",
        f"plant.meas_noise_std={sigma}",
        "plant.seed=3",
        f"estimator.meas_noise_std={sigma}",
        "controller.horizon=5",
    )
    controller = build_controller(setup.config, setup.robot)
    predicted = []

    class Recording:
        name, preview_samples = "npgmv", controller.preview_samples

        def reset(self):
            controller.reset()

        def step(self, q, preview):
            tau = controller.step(q, preview)
            predicted.append(controller.prediction()[:2])  # x^(t+1|t), positions
            return tau

    result = simulate(setup.plant, Recording(), setup.reference, setup.loop)
    rng = np.random.default_rng(3)  # the simulator's noise, drawn the same way
    noise = np.array([rng.normal(0.0, sigma, 2) for _ in range(len(result.t))])
    est_err = np.array(predicted[:-1]) - result.q[1:]
    meas_err = noise[1:]
    assert np.sqrt(np.mean(est_err**2)) < 0.8 * np.sqrt(np.mean(meas_err**2))


STEP = ["plant.tau_limit=50.0", "trajectory.settle_s=0.5", "estimator.disturbance_std=10.0"]


@pytest.fixture
def step_file(tmp_path):
    path = tmp_path / "step.toml"
    path.write_text(
        "waypoints = [[0.0, 0.0], [0.5, 0.5]]\ndwell_s = [0.1, 1.5]\n"
        "max_velocity = 50.0\nmax_acceleration = 5000.0\nmax_jerk = 500000.0\n"
    )
    return f"trajectory.file={path}"


def test_antiwindup_weighting_settles_a_saturating_step_without_windup(step_file):
    """A 0.5 rad step against a 50 N·m limit: the plain linear weighting, blind to the limit,
    winds its disturbance estimate up and overshoots; the weighting that knows the limit settles."""
    plain = Setup.from_config(
        load_config("paper-two-link", [step_file, *STEP, "controller.knows_tau_limit=false"])
    ).run()
    aware = Setup.from_config(
        load_config("paper-two-link", [step_file, *STEP, "controller.antiwindup_gain=100.0"])
    ).run()
    assert np.mean(np.any(np.abs(aware.tau_cmd) >= 50.0 * (1 - 1e-9), axis=1)) > 0.2  # saturates
    overshoot = lambda r: (r.q - 0.5).max(axis=0)
    assert np.all(overshoot(aware) < 0.5 * overshoot(plain))
    assert np.abs(aware.q[-1] - 0.5).max() < 1e-6
    assert np.abs(plain.q[-1] - 0.5).max() > 1e-2


def test_returned_controls_satisfy_condition_40_with_the_saturating_weighting(setup_of):
    setup = setup_of("paper-two-link", "controller.antiwindup_gain=50.0", "plant.tau_limit=20.0")
    law = build_controller(setup.config, setup.robot).law
    rng = np.random.default_rng(0)
    x, R = rng.normal(size=law.linear.n_states), 2000 * rng.normal(size=(law.horizon + 1, 2))
    U = law.future_controls(x, R)
    assert np.abs(U).max() > 20.0  # some blocks beyond the limit: the nonlinear part is active
    assert np.abs(law.condition_residual(U, x, R)).max() < 1e-9 * np.abs(R).max()


NON_MINIMUM_PHASE = [  # P_c = K_P - K_D (1 - z^-1)/Ts: a zero outside the unit circle
    "weighting.A=[[0.0, 0.0], [0.0, 0.0]]",
    "weighting.B=[[1.0, 0.0], [0.0, 1.0]]",
    "weighting.C=[[50000.0, 0.0], [0.0, 50000.0]]",
    "weighting.D=[[-48000.0, 0.0], [0.0, -48000.0]]",
]


def test_stability_condition_refuses_a_design_whose_inverse_is_unstable(setup_of):
    setup = setup_of("paper-two-link", *NON_MINIMUM_PHASE)
    with pytest.raises(ConfigError, match="Theorem 4.1"):
        build_controller(setup.config, setup.robot)
    # and the check is right: run anyway and the loop diverges
    cfg = load_config("paper-two-link", NON_MINIMUM_PHASE + ["controller.stability_check=warn"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        controller = build_controller(cfg, setup.robot)
    assert controller.stability_radius > 1 and "Theorem 4.1" in str(caught[0].message)
    with pytest.raises(RunStopped, match="non-finite"):
        simulate(setup.plant, controller, setup.reference, setup.loop)


def test_the_shipped_designs_pass_the_stability_condition(setup_of):
    for name, extra in [
        ("paper-two-link", []),
        ("paper-two-link-tuned", []),
        ("arm", ["robot.model=panda"]),
    ]:
        setup = setup_of(name, *extra)
        radius = build_controller(setup.config, setup.robot).stability_radius
        assert 0 < radius < 1, name


def test_a_non_finite_estimate_stops_the_controller_with_the_time(setup_of):
    setup = setup_of("paper-two-link", "controller.horizon=2")
    controller = build_controller(setup.config, setup.robot)
    window = setup.reference.window(0, controller.preview_samples)
    controller.step(np.zeros(2), Preview(0, 0.0, window, np.zeros(2), np.zeros(2)))
    with pytest.raises(RunStopped, match=r"t = 0\.0020 s"):
        controller.step(
            np.array([np.nan, 0.0]), Preview(1, 0.002, window, np.zeros(2), np.zeros(2))
        )


class Huge:
    """A controller that asks for 1e300 N·m: the plant's state overflows within a sample."""

    name, preview_samples = "huge", 0

    def reset(self):
        pass

    def step(self, q, preview):
        return np.full(2, 1e300)


def test_a_diverging_plant_stops_the_run_at_the_first_non_finite_measurement(paper_setup):
    setup = paper_setup
    with pytest.raises(RunStopped, match=r"non-finite state at t = 0\.\d+ s"):
        simulate(setup.plant, Huge(), setup.reference, LoopOptions(tau_limit=np.inf))


def test_a_plant_that_diverged_runs_again_as_a_new_one(setup_of):
    """The loop resets the plant and the controller before the first sample: a Setup shared
    between tests (tests/conftest.py) runs as a fresh one, even after a run that overflowed."""
    shared = setup_of("paper-two-link", "trajectory.settle_s=0.2")
    assert setup_of("paper-two-link", "trajectory.settle_s=0.2") is shared
    fresh = Setup.from_config(load_config("paper-two-link", ["trajectory.settle_s=0.2"]))
    first = shared.run()
    with pytest.raises(RunStopped, match="non-finite"):
        simulate(shared.plant, Huge(), shared.reference, LoopOptions(tau_limit=np.inf))
    again, new = shared.run(), fresh.run()
    for result in (first, again):
        np.testing.assert_array_equal(result.q, new.q)
        np.testing.assert_array_equal(result.tau, new.tau)
