"""The linear subsystem of the plant (paper eqs. 2-3) and the error weighting P_c (eq. 5).

    x(t+1) = A x(t) + B u0(t-k) + D xi(t)          (2)
    y(t)   = C x(t) + E u0(t-k)                     (3)

`C`, `E` give the output the controller regulates (after the weighting P_c is augmented into the
state it is the weighted output y_p of eq. 5); `C_meas`, `E_meas` give the output that is measured
(joint positions for an arm), which the Kalman filter uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from npgmv_robotics.errors import BadArgument, show

#: the largest delay k a design takes (samples): its fused step's matrices grow as k^2
#: (a two-link arm: 130 MB at 2000, over 2 GiB at 8000)
MAX_DELAY = 1000


def as_matrix(value, rows: int | None, cols: int | None, field: str) -> np.ndarray:
    """A finite float matrix of the given shape (None: any), or BadArgument naming `field`
    (the argument it was given as)."""
    if np.iscomplexobj(value):
        raise BadArgument(field, "must be real, got a complex matrix")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise BadArgument(field, "must be a matrix of numbers") from None
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1) if cols == 1 else arr.reshape(1, -1)
    if arr.ndim != 2:
        raise BadArgument(field, f"must be a 2-D matrix, got {arr.ndim} dimensions")
    if (rows is not None and arr.shape[0] != rows) or (cols is not None and arr.shape[1] != cols):
        want = f"({'any' if rows is None else rows}, {'any' if cols is None else cols})"
        raise BadArgument(field, f"has shape {arr.shape}, expected {want}")
    if not np.all(np.isfinite(arr)):
        raise BadArgument(field, "contains NaN or infinite entries")
    return arr


@dataclass(frozen=True, init=False)
class LinearSubsystem:
    """The linear subsystem W_0 = z^-k W_0k of eqs. (2)-(3), shapes checked once at construction.

    Attributes: A (n, n), B (n, m), C (p, n), D (n, q), E (p, m), delay k >= 0 (samples),
    C_meas (r, n) and E_meas (r, m) for the measured output (default: C, E).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    E: np.ndarray
    delay: int
    C_meas: np.ndarray
    E_meas: np.ndarray

    def __init__(self, A, B, C, D=None, E=None, delay: int = 0, C_meas=None, E_meas=None) -> None:
        A = as_matrix(A, None, None, "A")
        n = A.shape[0]
        if A.shape[1] != n:
            raise BadArgument("A", f"must be square, got shape {A.shape}")
        B = as_matrix(B, n, None, "B")
        m = B.shape[1]
        C = as_matrix(C, None, n, "C")
        p = C.shape[0]
        D = np.zeros((n, 1)) if D is None else as_matrix(D, n, None, "D")
        E = np.zeros((p, m)) if E is None else as_matrix(E, p, m, "E")
        if (
            isinstance(delay, bool)
            or not isinstance(delay, (int, np.integer))
            or not 0 <= delay <= MAX_DELAY
        ):
            raise BadArgument(
                "delay", f"must be an integer in [0, {MAX_DELAY}] (samples), got {delay!r}"
            )
        if C_meas is None:
            C_meas, E_meas = C, E
        else:
            C_meas = as_matrix(C_meas, None, n, "C_meas")
            E_meas = (
                np.zeros((C_meas.shape[0], m))
                if E_meas is None
                else as_matrix(E_meas, C_meas.shape[0], m, "E_meas")
            )
        for name, value in dict(
            A=A, B=B, C=C, D=D, E=E, delay=int(delay), C_meas=C_meas, E_meas=E_meas
        ).items():
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    @property
    def n_outputs(self) -> int:
        return self.C.shape[0]

    @property
    def is_strictly_proper(self) -> bool:
        """E = 0: u0(t-k) reaches the output only one sample later."""
        return not np.any(self.E)


@dataclass(frozen=True)
class Weighting:
    """A discrete linear filter P_c(z^-1) in state-space form: w(t+1) = Aw w + Bw y, y_p = Cw w + Dw y."""

    Aw: np.ndarray
    Bw: np.ndarray
    Cw: np.ndarray
    Dw: np.ndarray

    def __post_init__(self) -> None:
        nw = np.atleast_1d(np.asarray(self.Aw)).shape[0] if np.asarray(self.Aw).size else 0
        Dw = as_matrix(self.Dw, None, None, "Dw")
        p_out, p_in = Dw.shape
        object.__setattr__(self, "Dw", Dw)
        object.__setattr__(self, "Aw", as_matrix(self.Aw, nw, nw, "Aw") if nw else np.zeros((0, 0)))
        object.__setattr__(
            self, "Bw", as_matrix(self.Bw, nw, p_in, "Bw") if nw else np.zeros((0, p_in))
        )
        object.__setattr__(
            self, "Cw", as_matrix(self.Cw, p_out, nw, "Cw") if nw else np.zeros((p_out, 0))
        )

    @property
    def n_states(self) -> int:
        return self.Aw.shape[0]

    def filter(self, signal: np.ndarray, w0: np.ndarray | None = None) -> np.ndarray:
        """Apply P_c to a sequence (T, p_in) -> (T, p_out), from filter state w0 (default: at rest on
        signal[0], i.e. the signal held at its first value for all earlier times)."""
        return self.run(signal, w0)[0]

    def run(
        self, signal: np.ndarray, w0: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """`filter`, also returning the filter state after the last sample."""
        signal = np.asarray(signal, dtype=float)
        w = self.rest_state(signal[0]) if w0 is None else np.array(w0, dtype=float)
        out = np.empty((signal.shape[0], self.Dw.shape[0]))
        for i, s in enumerate(signal):
            out[i] = self.Cw @ w + self.Dw @ s
            w = self.Aw @ w + self.Bw @ s
        return out, w

    def rest_state(self, y: np.ndarray) -> np.ndarray:
        """The filter state after the input has been constant at y forever: w = (I - Aw)^-1 Bw y
        (zero where Aw has an eigenvalue at 1)."""
        if not self.n_states:
            return np.zeros(0)
        try:
            return np.linalg.solve(np.eye(self.n_states) - self.Aw, self.Bw @ y)
        except np.linalg.LinAlgError:  # an integrating weighting has no rest state: start at 0
            return np.zeros(self.n_states)


def as_gain(K, n: int, name: str) -> np.ndarray:
    """A gain as an (n, n) matrix: a scalar (the same for every joint), a vector of n per-joint
    values (a diagonal), or an (n, n) matrix; finite, one error line naming `name` otherwise."""
    if np.iscomplexobj(K):
        raise BadArgument(name, "must be real, got a complex gain")
    try:
        K = np.asarray(K, dtype=float)
    except (TypeError, ValueError):
        raise BadArgument(name, "must be a number or an array of numbers") from None
    if K.ndim == 0:
        K = float(K) * np.eye(n)
    elif K.ndim == 1 and K.shape == (n,):
        K = np.diag(K)
    elif K.shape != (n, n):
        raise BadArgument(
            name,
            f"must be a scalar, {n} per-joint values or an {n} x {n} matrix, got shape {K.shape}",
        )
    if not np.all(np.isfinite(K)):
        raise BadArgument(name, "contains NaN or infinite entries")
    return K


def pd_weighting(Kp, Kd, ts: float) -> Weighting:
    """P_c(z^-1) = K_P + K_D (1 - z^-1)/Ts, the discrete PD of the paper's example (section V).

    One filter state per joint holds y(t-1): y_p(t) = (K_P + K_D/Ts) y(t) - (K_D/Ts) y(t-1).
    """
    Kp = np.atleast_2d(np.asarray(Kp, dtype=float))
    Kd = np.atleast_2d(np.asarray(Kd, dtype=float))
    n = Kp.shape[0]
    return Weighting(Aw=np.zeros((n, n)), Bw=np.eye(n), Cw=-Kd / ts, Dw=Kp + Kd / ts)


def filtered_pd_weighting(Kp, Kd, ts: float, tf: float) -> Weighting:
    """P_c(z^-1) = K_P + K_D (1 - z^-1) / (Ts + T_f (1 - z^-1)): the PD with its derivative
    low-pass filtered with time constant T_f (s); T_f = 0 is `pd_weighting`. The backward
    difference has its largest gain 2 K_D / Ts at the Nyquist frequency; the filter caps it at
    2 K_D / (Ts + 2 T_f).

    Two filter states per joint, w = [y(t-1), d(t-1)] with d the filtered derivative:
    d(t) = a d(t-1) + c (y(t) - y(t-1)), a = T_f / (Ts + T_f), c = K_D / (Ts + T_f), and
    y_p(t) = K_P y(t) + d(t).
    """
    Kp = np.atleast_2d(np.asarray(Kp, dtype=float))
    Kd = np.atleast_2d(np.asarray(Kd, dtype=float))
    if not tf > 0:
        return pd_weighting(Kp, Kd, ts)
    n = Kp.shape[0]
    a, c = tf / (ts + tf), Kd / (ts + tf)
    eye, Z = np.eye(n), np.zeros((n, n))
    return Weighting(
        Aw=np.block([[Z, Z], [-c, a * eye]]),
        Bw=np.vstack([eye, c]),
        Cw=np.hstack([-c, a * eye]),
        Dw=Kp + c,
    )


#: the most joints `double_integrator` builds a model for (its matrices are (3n)^2)
MAX_JOINTS = 1000


def sample_time(ts: object) -> float:
    """The sample time as a float, finite, > 0 and at most 1e6 s (ts**2 overflows beyond
    1e154); one BadArgument naming ts otherwise (bool, strings, arrays refused)."""
    if isinstance(ts, bool) or not isinstance(ts, (int, float, np.integer, np.floating)):
        raise BadArgument("ts", f"must be a number of seconds > 0, got {show(ts)}")
    if not (np.isfinite(ts) and 0 < ts <= 1e6):
        raise BadArgument("ts", f"must be finite, > 0 and <= 1e6 s, got {show(ts)}")
    return float(ts)


def double_integrator(
    n_joints: int,
    ts: float,
    delay: int = 0,
    accel_noise_std: float = 1.0,
    disturbance_std: float = 0.0,
) -> LinearSubsystem:
    """One zero-order-hold double integrator per joint: the arm's linear part with u0 = q_ddot.

    State x = [q (n), v (n)]; x(t+1) = [[I, Ts I], [0, I]] x(t) + [Ts^2/2 I; Ts I] u0(t-k);
    y = q. D models white acceleration noise of the given standard deviation (rad/s^2), which
    the Kalman filter uses as process noise.

    With disturbance_std > 0 the state gains an input disturbance d (n), integrated white noise
    on u0 through D: x = [q, v, d], the joints accelerate by u0(t-k) + d(t), and
    d(t+1) = d(t) + disturbance_std xi_d(t). The Kalman filter then estimates d, and the
    predictions carry it: tracking becomes offset-free against model error.
    """
    if not ts > 0 or not np.isfinite(ts):
        raise BadArgument("ts", f"sample time must be > 0 s, got {ts!r}")
    if ts > 1e6:  # ts**2 overflows beyond 1e154
        raise BadArgument("ts", f"sample time must be <= 1e6 s, got {ts!r}")
    if (
        isinstance(n_joints, bool)
        or not isinstance(n_joints, (int, np.integer))
        or not 1 <= n_joints <= MAX_JOINTS
    ):
        raise BadArgument("n_joints", f"must be an integer in [1, {MAX_JOINTS}], got {n_joints!r}")
    n, eye, zero = n_joints, np.eye(n_joints), np.zeros((n_joints, n_joints))
    A = np.block([[eye, ts * eye], [zero, eye]])
    B = np.vstack([0.5 * ts**2 * eye, ts * eye])
    C = np.hstack([eye, zero])
    if not disturbance_std:
        return LinearSubsystem(A, B, C, D=accel_noise_std * B, delay=delay)
    A = np.block([[A, B], [np.zeros((n, 2 * n)), eye]])
    D = np.block([[accel_noise_std * B, np.zeros((2 * n, n))], [zero, disturbance_std * eye]])
    return LinearSubsystem(A, np.vstack([B, zero]), np.hstack([C, zero]), D=D, delay=delay)


def augment_weighting(plant: LinearSubsystem, Pc: Weighting) -> LinearSubsystem:
    """Augment the weighting y_p = P_c y into the state model (eq. 5): y_p = C_p x_a + E_p u0(t-k).

    x_a = [x; w] with w(t+1) = Aw w + Bw (C x + E u0(t-k)). The measured output stays y = C x + E u0.
    """
    n, nw = plant.n_states, Pc.n_states
    if Pc.Dw.shape[1] != plant.n_outputs:
        raise BadArgument(
            "Pc", f"weights {Pc.Dw.shape[1]} outputs, the plant has {plant.n_outputs}"
        )
    A = np.block([[plant.A, np.zeros((n, nw))], [Pc.Bw @ plant.C, Pc.Aw]])
    B = np.vstack([plant.B, Pc.Bw @ plant.E])
    D = np.vstack([plant.D, np.zeros((nw, plant.D.shape[1]))])
    Cp = np.hstack([Pc.Dw @ plant.C, Pc.Cw])
    Ep = Pc.Dw @ plant.E
    C_meas = np.hstack([plant.C_meas, np.zeros((plant.C_meas.shape[0], nw))])
    return LinearSubsystem(
        A, B, Cp, D=D, E=Ep, delay=plant.delay, C_meas=C_meas, E_meas=plant.E_meas
    )
