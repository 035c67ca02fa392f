"""The linear part of one sample of the NPGMV loop, fused offline into one matrix product.

Everything in a step that is linear depends only on the design: the Kalman measurement update
(x^(t|t) = x^(t|t-1) + K (y - C x^(t|t-1) - E u0(t-k))), its time update
(x^(t|t-1) = A x^(t-1|t-1) + B u0(t-k-1)), the k-step predictor (eqs. 9-10), the weighting of
the newest reference sample (y_p = P_c r, eq. 5) and the predicted free output C_N A_N
x^(t+k|t) (eq. 11), and with it b = P_CN (R - C_N A_N x^(t+k|t)) = P_CN R - C_phi x^(t+k|t)
(eqs. 17, 39). With the step's state kept in one vector

    s = [x^(t-1|t-1), u0(t-k-1) ... u0(t-1), w, z0, R, y(t), r(t+L)]

(w the weighting's state, z0 the initial x^(0|-1), zero after the first sample, R the window of
weighted references r_p before this sample, y the measurement and r the newest preview sample,
both written in place), one product M s gives the next state, x^(t+k|t), b and
r_p(t+L) = P_c r(t+L), which `commit` appends to the window (a shift: cheaper than a block of
M at long horizons). The nonlinear work left per sample is the law's (W_1k at x^(t+k|t), its
solve): `NPGMV.control_at(x_pred, b)`.

With c identical decoupled channels (law/channels.py: one double integrator per joint, the same
PD weighting and measurement noise on every joint) M is built for one channel and acts on s seen
as an (n_s, c) matrix: the product is M_s S, (n_s x c), with M = M_s (x) I_c never formed.

The step writes only into buffers made here, all in one bytearray (`memory`) that no array
seeing it owns, so that none can be resized under the compiled kernel; `x_pred` is a view into
them, valid until the next `advance`. (Pinocchio and LAPACK return their small results, m x m at most, as new arrays.)
"""

from __future__ import annotations

import numpy as np

from npgmv_robotics.errors import BadArgument
from npgmv_robotics.law.channels import single_channel_weighting
from npgmv_robotics.law.estimation import SteadyStateKalmanFilter
from npgmv_robotics.law.linear import LinearSubsystem, Weighting
from npgmv_robotics.law.npgmv import NPGMV


class FusedLinearStep:
    """The fused linear part of the loop for `law`, with its Kalman filter `filter` and the
    weighting `weighting` (P_c) of the references: `start`, then per sample `advance` (before
    the law's solve) and `commit` (with the u0 believed applied)."""

    def __init__(
        self,
        linear: LinearSubsystem,
        filter: SteadyStateKalmanFilter,
        weighting: Weighting,
        law: NPGMV,
    ) -> None:
        c, channel, K = filter.channels, filter.channel_model, filter.channel_gain
        Pc = single_channel_weighting(weighting, c) if c > 1 else weighting
        if Pc is None or not law.has_channel_factors(c):  # not per channel after all: at once
            c, channel, Pc, K = 1, linear, weighting, filter.gain
        self.channels = c
        A, B, Cm, Em = channel.A, channel.B, channel.C_meas, channel.E_meas
        k, N1, lead = linear.delay, law.horizon + 1, law.lead
        nx, mi, r = A.shape[0], B.shape[1], Cm.shape[0]
        nw, p, ni = Pc.n_states, Pc.Dw.shape[0], Pc.Dw.shape[1]
        if p * c != law.n_outputs or p != channel.C.shape[0]:
            raise BadArgument("weighting", "its outputs are not the law's weighted outputs")

        # columns of s (per channel); R is the window r_p(t+o-1+i), i = 0..N (o the preview
        # offset) that the sample advances by one
        sizes = {"xu": nx, "h": (k + 1) * mi, "w": nw, "z0": nx, "R": N1 * p, "y": r, "r": ni}
        cols, start = {}, 0
        for name, size in sizes.items():
            cols[name] = slice(start, start + size)
            start += size
        ns = start

        def select(name: str, offset: int = 0, size: int | None = None) -> np.ndarray:
            block = cols[name]
            size = block.stop - block.start - offset if size is None else size
            S = np.zeros((size, ns))
            S[:, block.start + offset : block.start + offset + size] = np.eye(size)
            return S

        h = [select("h", j * mi, mi) for j in range(k + 1)]  # u0(t-k-1+j)
        Z = A @ select("xu") + B @ h[0] + select("z0")  # x^(t|t-1)
        X_upd = (np.eye(nx) - K @ Cm) @ Z + K @ select("y")  # x^(t|t)
        if k:
            X_upd -= K @ Em @ h[1]
        X_pred = np.linalg.matrix_power(A, k) @ X_upd  # eq. (9)
        AiB = B
        for j in range(1, k + 1):  # A^(j-1) B u0(t-j), u0(t-j) = h[k+1-j]
            X_pred += AiB @ h[k + 1 - j]
            AiB = A @ AiB
        CA = [channel.C @ np.linalg.matrix_power(A, lead)]
        for _ in range(N1 - 1):
            CA.append(CA[-1] @ A)
        rp = Pc.Cw @ select("w") + Pc.Dw @ select("r")  # r_p(t+L) = P_c r(t+L)
        window = np.vstack([select("R", p), rp])  # r_p(t+o+i), i = 0..N
        rows = {
            "xu": X_upd,
            "h": np.vstack([*h[1:], np.zeros((mi, ns))]),
            "w": Pc.Aw @ select("w") + Pc.Bw @ select("r"),
            "z0": np.zeros((nx, ns)),
            "x_pred": X_pred,
            # b = P_CN (R - C_N A_N x^(t+k|t)), eqs. (11), (17), (39)
            "b": law.channel_P_CN(c) @ (window - np.vstack(CA) @ X_pred),
            "rp": rp,  # the window itself is shifted by `commit`, not by the product
        }
        M = np.vstack(list(rows.values()))
        # M, s and the product out live in one bytearray, seen through arrays that do not own it:
        # NumPy refuses to resize them, and the bytearray refuses to be resized while they (or
        # the compiled kernel, which holds it) see it (law/compiled.py)
        self.memory = bytearray(8 * (M.size + ns * c + M.shape[0] * c))
        arena = np.frombuffer(self.memory, dtype=float)
        self._M: np.ndarray = arena[: M.size].reshape(M.shape)
        self._M[:] = M
        out_rows, start = {}, 0
        for name, block in rows.items():
            out_rows[name] = slice(start, start + block.shape[0])
            start += block.shape[0]

        def flat(block: slice) -> slice:
            return slice(block.start * c, block.stop * c)

        self._s = arena[M.size : M.size + ns * c]
        self._S = self._s.reshape(ns, c)
        self._out = arena[M.size + ns * c :]
        self._Out = self._out.reshape(-1, c)
        self._y, self._r = self._s[flat(cols["y"])], self._s[flat(cols["r"])]
        self._state = flat(slice(0, cols["z0"].stop))  # xu, h, w, z0: the same in s and out
        self._z0 = self._s[flat(cols["z0"])]
        self._w = self._s[flat(cols["w"])]
        self._R_flat = self._s[flat(cols["R"])]
        self._R = self._R_flat.reshape(N1, p * c)
        self._rp = self._out[flat(out_rows["rp"])]
        self._pc = p * c
        self._u0_slot = self._out[flat(out_rows["h"])][k * mi * c :]
        self.x_pred = self._out[flat(out_rows["x_pred"])]
        self.b = self._out[flat(out_rows["b"])].reshape(N1, -1)
        self._n_blocks = N1
        self._weighting = weighting
        self._offset = law.preview_offset
        self._A, self._B, self._xu, self._h0 = A, B, flat(cols["xu"]), flat(cols["h"])
        self._mi = mi

    def buffers(self) -> dict[str, np.ndarray]:
        """The arrays the step works in, by name (law/compiled.py's kernel works in the same
        ones): M, the state s and the product out, the views y and r (written by `advance`),
        x_pred and b (read after it), the state rows copied out -> s by `commit` (state_src,
        state_dst), the window R and r_p(t+L) appended to it (window, rp), and the slot of the
        u0 believed applied (u0_slot); all of them views of `memory`, a bytearray."""
        return {
            "M": self._M,
            "s": self._s,
            "out": self._out,
            "y": self._y,
            "r": self._r,
            "x_pred": self.x_pred,
            "state_src": self._out[self._state],
            "state_dst": self._s[self._state],
            "window": self._R_flat,
            "rp": self._rp,
            "u0_slot": self._u0_slot,
            "b": self.b,
        }

    @property
    def size(self) -> tuple[int, int]:
        """The shape of the fused matrix M_s (rows, columns): the per-channel product."""
        return int(self._M.shape[0]), int(self._M.shape[1])

    def start(self, x0: np.ndarray, preview_q: np.ndarray) -> None:
        """Begin a run: x^(0|-1) = x0 and the weighting run over the preview's first L samples
        (preview_q: (L+1, p_in), the window of the first sample), so that the first `advance`
        completes the window exactly as every later one does."""
        Pc, offset = self._weighting, self._offset
        self._s[:] = 0.0
        self._z0[:] = x0
        head = preview_q[:-1]
        if len(head):
            rp, w = Pc.run(head)
            window = rp[offset - 1 :] if offset else np.vstack([rp[:1], rp])
        else:  # L = 0: nothing before the newest sample
            w = Pc.rest_state(preview_q[0])
            window = np.zeros(self._R.shape)
        self._w[:] = w
        self._R[:] = window

    def advance(self, y: np.ndarray, r_newest: np.ndarray) -> np.ndarray:
        """The linear part of the sample, one product: measurement y(t), newest preview sample
        r(t+L). Returns x^(t+k|t) and leaves b = P_CN (R - C_N A_N x^(t+k|t)) in `b`, as N+1
        rows of m (eqs. 17, 39)."""
        self._y[:] = y
        self._r[:] = r_newest
        np.dot(self._M, self._S, out=self._Out)
        return self.x_pred

    def commit(self, u0: np.ndarray) -> None:
        """End the sample with the u0(t) the model believes was applied: the state advanced, the
        window shifted by one sample with r_p(t+L) appended."""
        self._u0_slot[:] = u0
        self._s[self._state] = self._out[self._state]
        R, pc = self._R_flat, self._pc
        R[:-pc] = R[pc:]  # an overlapping copy: a memmove, no temporary
        R[-pc:] = self._rp

    def filtered(self) -> np.ndarray:
        """x^(t|t), the measurement update of the last sample, after `commit` (a view into the
        step's state, in the full layout, valid until the next `advance`; x^(-1|-1) = 0 before
        the first sample)."""
        return self._s[self._xu]

    def prediction(self) -> np.ndarray:
        """x^(t+1|t) after `commit` (x^(0|-1) before the first sample), in the full layout."""
        c = self.channels
        XU = self._s[self._xu].reshape(-1, c)
        H0 = self._s[self._h0][: self._mi * c].reshape(-1, c)
        return (self._A @ XU + self._B @ H0).ravel() + self._z0
