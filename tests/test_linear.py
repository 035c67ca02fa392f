"""The linear subsystem (eqs. 2-3), the arm's double integrator and the weighting of eq. (5)."""

import numpy as np
import pytest
import scipy.signal

from npgmv_robotics.errors import BadArgument
from npgmv_robotics.law.linear import (
    LinearSubsystem,
    augment_weighting,
    double_integrator,
    pd_weighting,
)


def test_double_integrator_is_the_zoh_discretisation():
    ts = 0.002
    Ac = np.array([[0.0, 1.0], [0.0, 0.0]])
    Ad, Bd, *_ = scipy.signal.cont2discrete((Ac, np.array([[0.0], [1.0]]), np.eye(2), 0), ts)
    sys = double_integrator(3, ts)
    for j in range(3):
        idx = [j, 3 + j]
        np.testing.assert_allclose(sys.A[np.ix_(idx, idx)], Ad, atol=1e-15)
        np.testing.assert_allclose(sys.B[idx, j], Bd[:, 0], atol=1e-15)
    assert sys.C.shape == (3, 6) and sys.is_strictly_proper


def test_pd_weighting_is_kp_plus_kd_backward_difference():
    rng = np.random.default_rng(0)
    ts, Kp, Kd = 0.002, np.diag([2000.0, 1500.0]), np.diag([100.0, 80.0])
    e = rng.normal(size=(50, 2))
    out = pd_weighting(Kp, Kd, ts).filter(e)
    expected = e @ Kp.T + np.vstack([np.zeros(2), np.diff(e, axis=0)]) @ Kd.T / ts
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-9)


def test_augmented_output_equals_weighting_applied_to_the_plant_output():
    rng = np.random.default_rng(1)
    ts, delay = 0.002, 2
    plant = double_integrator(2, ts, delay=delay)
    Pc = pd_weighting(2000 * np.eye(2), 100 * np.eye(2), ts)
    aug = augment_weighting(plant, Pc)
    u0 = rng.normal(size=(40, 2))
    x, xa, ys, yps = np.zeros(4), np.zeros(6), [], []
    for t in range(40):
        ud = u0[t - delay] if t >= delay else np.zeros(2)
        ys.append(plant.C @ x)
        yps.append(aug.C @ xa + aug.E @ ud)
        np.testing.assert_allclose(aug.C_meas @ xa, plant.C @ x, atol=1e-14)
        x, xa = plant.A @ x + plant.B @ ud, aug.A @ xa + aug.B @ ud
    np.testing.assert_allclose(np.array(yps), Pc.filter(np.array(ys)), atol=1e-9)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(A=np.eye(2), B=np.ones((3, 1)), C=np.ones((1, 2))), "B"),
        (dict(A=np.ones((2, 3)), B=np.ones((2, 1)), C=np.ones((1, 2))), "A"),
        (dict(A=np.eye(2), B=np.ones((2, 1)), C=np.ones((1, 3))), "C"),
        (dict(A=np.eye(2), B=np.ones((2, 1)), C=np.ones((1, 2)), E=np.ones((2, 1))), "E"),
        (dict(A=[[1.0, np.nan], [0, 1]], B=np.ones((2, 1)), C=np.ones((1, 2))), "A"),
        (dict(A=np.eye(2), B=np.ones((2, 1)), C=np.ones((1, 2)), delay=-1), "delay"),
        (dict(A=np.eye(2), B=np.ones((2, 1)), C=np.ones((1, 2)), D=np.ones((3, 1))), "D"),
    ],
)
def test_shapes_and_values_are_checked_at_construction(kwargs, field):
    """Each refusal names the argument (BadArgument), never a config key."""
    with pytest.raises(BadArgument, match=f"^{field}: ") as caught:
        LinearSubsystem(**kwargs)
    assert caught.value.argument == field


def test_zero_sample_time_is_refused():
    with pytest.raises(BadArgument, match="^ts: sample time must be > 0 s, got 0.0$"):
        double_integrator(2, 0.0)


def test_filtered_pd_weighting_is_the_filtered_difference_equation():
    """y_p = K_P y + d, d(t) = a d(t-1) + c (y(t) - y(t-1)), a = T_f/(Ts+T_f), c = K_D/(Ts+T_f),
    stepped by hand; T_f = 0 is the plain PD weighting; the Nyquist gain is 2 K_D/(Ts + 2 T_f)."""
    from npgmv_robotics.law.linear import filtered_pd_weighting

    ts, tf, kp, kd = 0.002, 0.005, 300.0, 20.0
    rng = np.random.default_rng(2)
    y = rng.normal(size=(50, 1))
    out, _ = filtered_pd_weighting([[kp]], [[kd]], ts, tf).run(y)
    a, c = tf / (ts + tf), kd / (ts + tf)
    d, prev, expected = 0.0, y[0, 0], []
    for yt in y[:, 0]:
        d = a * d + c * (yt - prev)
        prev = yt
        expected.append(kp * yt + d)
    np.testing.assert_allclose(out[:, 0], expected, rtol=1e-12)
    plain, _ = pd_weighting([[kp]], [[kd]], ts).run(y)
    np.testing.assert_allclose(filtered_pd_weighting([[kp]], [[kd]], ts, 0.0).run(y)[0], plain)
    alternating = np.array([[(-1.0) ** i] for i in range(400)])
    tail = filtered_pd_weighting([[0.0]], [[kd]], ts, tf).run(alternating)[0][-1, 0]
    assert abs(abs(tail) - 2 * kd / (ts + 2 * tf)) < 1e-6 * kd / ts
