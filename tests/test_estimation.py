"""The k-step predictor (eqs. 9-10) and the steady-state Kalman filter."""

import numpy as np
import pytest

from npgmv_robotics.errors import BadArgument
from npgmv_robotics.law.estimation import KStepPredictor, SteadyStateKalmanFilter
from npgmv_robotics.law.linear import (
    LinearSubsystem,
    augment_weighting,
    double_integrator,
    pd_weighting,
)


@pytest.mark.parametrize("k", [0, 1, 4])
def test_predictor_equals_stepping_the_model_k_times(k):
    rng = np.random.default_rng(k)
    A = rng.normal(size=(3, 3)) * 0.5
    sys = LinearSubsystem(A, rng.normal(size=(3, 2)), rng.normal(size=(1, 3)), delay=k)
    x, past = rng.normal(size=3), rng.normal(size=(k, 2))
    expected = x.copy()
    for j in range(k):  # x(t+1) = A x(t) + B u0(t-k): the inputs already sent, oldest first
        expected = A @ expected + sys.B @ past[j]
    pred = KStepPredictor(sys)
    np.testing.assert_allclose(pred.predict(x, past), expected, rtol=1e-12)
    assert pred.A_k.shape == (3, 3)  # the filter state does not grow with k


def test_kalman_estimate_beats_the_raw_measurement():
    ts, n, sigma = 0.002, 2, 1e-3
    sys = augment_weighting(
        double_integrator(n, ts, accel_noise_std=5.0),
        pd_weighting(2000 * np.eye(n), 100 * np.eye(n), ts),
    )
    kf = SteadyStateKalmanFilter(sys, sigma)
    eig = np.abs(np.linalg.eigvals(sys.A - sys.A @ kf.gain @ sys.C_meas))
    assert eig.max() < 1.0  # the estimation error decays
    rng = np.random.default_rng(0)
    x = np.zeros(sys.n_states)
    kf.reset(x)
    err_est, err_meas = [], []
    for t in range(3000):
        u0 = np.array([np.sin(3 * t * ts), np.cos(2 * t * ts)]) * 5
        y = sys.C_meas @ x + rng.normal(0, sigma, n)
        xh = kf.update(y, np.zeros(n))
        if t > 500:
            err_est.append(xh[:n] - x[:n])
            err_meas.append(y - x[:n])
        kf.predict(u0)
        x = sys.A @ x + sys.B @ u0 + sys.D @ rng.normal(size=sys.D.shape[1])
    rms = lambda e: np.sqrt(np.mean(np.square(e)))
    assert rms(err_est) < 0.7 * rms(err_meas)


def test_bad_noise_is_refused():
    sys = double_integrator(1, 0.01)
    with pytest.raises(BadArgument, match="^meas_noise_std: must be finite and > 0"):
        SteadyStateKalmanFilter(sys, 0.0)
