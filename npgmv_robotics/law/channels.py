"""Identical decoupled channels: a model X = X_s (x) I_c in the group-major state layout the
arm's models use ([q (n), v (n), ...]: one entry of each group per joint).

The arm's linear subsystem, its PD weighting and its measurement are built from products of
multiples of identities, so the structure holds exactly, bit for bit, when it holds at all; it is
checked exactly here and everything derived from it (the Kalman gain, the predictions) is then
computed for one channel and repeated, rather than computed for all and detected afterwards.
"""

from __future__ import annotations

import numpy as np

from npgmv_robotics.law.linear import LinearSubsystem, Weighting


def channel_block(X: np.ndarray, c: int) -> np.ndarray | None:
    """X_s with X = X_s (x) I_c exactly, or None."""
    rows, cols = X.shape
    if c < 1 or rows % c or cols % c:
        return None
    Xs = np.ascontiguousarray(X[::c, ::c])
    return Xs if np.array_equal(X, np.kron(Xs, np.eye(c))) else None


def single_channel(linear: LinearSubsystem, c: int) -> LinearSubsystem | None:
    """One channel of a linear subsystem made of c identical decoupled ones, or None."""
    parts = {
        name: channel_block(getattr(linear, name), c)
        for name in ("A", "B", "C", "D", "E", "C_meas", "E_meas")
    }
    if any(part is None for part in parts.values()):
        return None
    return LinearSubsystem(delay=linear.delay, **parts)


def single_channel_weighting(Pc: Weighting, c: int) -> Weighting | None:
    """One channel of a weighting made of c identical decoupled ones, or None."""
    Aw, Bw, Cw, Dw = (channel_block(np.asarray(M, float), c) for M in (Pc.Aw, Pc.Bw, Pc.Cw, Pc.Dw))
    if Aw is None or Bw is None or Cw is None or Dw is None:
        return None
    return Weighting(Aw=Aw, Bw=Bw, Cw=Cw, Dw=Dw)


def uniform(values, c: int) -> float | None:
    """The common value of a scalar or of c equal values, or None."""
    arr = np.broadcast_to(np.asarray(values, dtype=float), (c,))
    return float(arr[0]) if np.all(arr == arr[0]) else None
