"""State estimation for the linear subsystem: a steady-state Kalman filter and the k-step
predictor of eqs. (9)-(10), so the filter's state does not grow with the delay k."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from npgmv_robotics.errors import BadArgument
from npgmv_robotics.law.channels import single_channel, uniform
from npgmv_robotics.law.linear import LinearSubsystem


class KStepPredictor:
    """x^(t+k|t) = A^k x^(t|t) + T_0(k, z^-1) B u0(t)  (eq. 9), with the FIR block (eq. 10)

        T_0(k, z^-1) B u0(t) = B u0(t-1) + A B u0(t-2) + ... + A^(k-1) B u0(t-k).

    A^k and [A^(k-1) B, ..., A B, B] are formed once; `past_u0` is the (k, m) array of the last k
    values u0(t-k), ..., u0(t-1), oldest first.
    """

    def __init__(self, linear: LinearSubsystem) -> None:
        A, B, k = linear.A, linear.B, linear.delay
        self.delay = k
        self.n_inputs = B.shape[1]
        self.A_k = np.linalg.matrix_power(A, k)
        blocks, AiB = [], B
        for _ in range(k):
            blocks.append(AiB)
            AiB = A @ AiB
        # columns for u0(t-k) (oldest, A^(k-1) B) first, u0(t-1) (B) last
        self.T0B = np.hstack(blocks[::-1]) if k else np.zeros((A.shape[0], 0))

    def predict(self, x_hat: np.ndarray, past_u0: np.ndarray) -> np.ndarray:
        """x^(t+k|t) from x^(t|t) and the last k inputs u0 (oldest first)."""
        if not self.delay:
            return x_hat
        return self.A_k @ x_hat + self.T0B @ np.ravel(past_u0)


def _steady_state_gain(linear: LinearSubsystem, std: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, P): the steady-state Kalman gain K = P C^T (C P C^T + R)^-1 and the prediction
    covariance P of the DARE, with R = diag(std^2)."""
    A, C = linear.A, linear.C_meas
    Q = linear.D @ linear.D.T
    R = np.diag(std**2)
    try:
        P = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise BadArgument(  # the model and its noise (D, and std) together: no single argument
            "noise_model", f"no steady-state Kalman gain for this model ({exc})"
        ) from None
    S = C @ P @ C.T + R
    return scipy.linalg.solve(S, C @ P, assume_a="pos").T, P


class SteadyStateKalmanFilter:
    """A Kalman filter for eqs. (2)-(3) with the steady-state gain computed once by scipy's DARE.

    Process noise D xi(t) with xi of identity covariance (the paper's convention), measurement
    y_m(t) = C_meas x(t) + E_meas u0(t-k) + v(t) with covariance R_f = diag(meas_noise_std^2).
    `update` gives x^(t|t); `predict` advances to x^(t+1|t) with the input u0(t-k).

    channels: c > 1 when the model is c identical decoupled channels (law/channels.py) measured
    with the same noise: the Riccati equation is then solved for one channel and the gain
    repeated, K = K_s (x) I_c (`channel_gain` is K_s, `channel_model` the one channel's
    subsystem), exactly; otherwise BadArgument (a ValueError).
    """

    def __init__(self, linear: LinearSubsystem, meas_noise_std, channels: int = 1) -> None:
        A, C = linear.A, linear.C_meas
        r = C.shape[0]
        std = np.broadcast_to(np.asarray(meas_noise_std, dtype=float), (r,))
        if not np.all(np.isfinite(std)) or np.any(std <= 0):
            raise BadArgument(
                "meas_noise_std", f"must be finite and > 0 (rad), got {meas_noise_std!r}"
            )
        self.channels = channels
        if channels > 1:
            channel = single_channel(linear, channels)
            if channel is None or uniform(std, r) is None:
                raise BadArgument(
                    "channels", f"the model is not {channels} identical decoupled channels"
                )
            gain_s, P_s = _steady_state_gain(channel, std[::channels])
            eye = np.eye(channels)
            self.channel_gain, self.channel_model = gain_s, channel
            self.gain, self.covariance = np.kron(gain_s, eye), np.kron(P_s, eye)
        else:
            self.gain, self.covariance = _steady_state_gain(linear, std)
            self.channel_gain, self.channel_model = self.gain, linear
        self.A, self.B, self.C, self.E = A, linear.B, C, linear.E_meas
        self._has_E = bool(np.any(self.E))
        self.x = np.zeros(A.shape[0])

    def reset(self, x0: np.ndarray) -> None:
        self.x = np.array(x0, dtype=float)

    def update(self, y_meas: np.ndarray, u0_delayed: np.ndarray) -> np.ndarray:
        """Measurement update: x^(t|t) = x^(t|t-1) + K (y_m - C x^(t|t-1) - E u0(t-k))."""
        innovation = y_meas - self.C @ self.x
        if self._has_E:
            innovation -= self.E @ u0_delayed
        self.x = self.x + self.gain @ innovation
        return self.x

    def predict(self, u0_delayed: np.ndarray) -> None:
        """Time update: x^(t+1|t) = A x^(t|t) + B u0(t-k)."""
        self.x = self.A @ self.x + self.B @ u0_delayed
