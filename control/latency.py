"""Command latency: estimate it from the robots' responses and predict past it.

Eq. (23) and the formation law assume that a command computed from the state at sample k acts
from sample k on. A link that delays commands (a slow radio, a loaded computer, a USB adapter
with a long latency timer) breaks that assumption, and at the gains that track well the
formation then falls into a limit cycle of the headings. The cure is the classic one (a Smith
predictor): know the delay, and compute the command for the state the robot will be in when
the command arrives.

The delay is not configured but measured, in half samples (0, T0/2, T0, …). After every sample
the estimator asks, for each candidate delay, how well the model of eq. (1) predicts the
velocities just measured from the previous measurement and the commands that were acting if
the delay were that; the squared misses are averaged with a forgetting factor and the best
candidate wins. While the commands do not change, all candidates predict alike and the estimate
stays where it was. The delay is the whole loop's: time from a SIP's measurement to the moment
its command acts (SIP transport + computing + command transport).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from . import model as M

FloatArray = NDArray[np.float64]


class LatencyEstimator:
    """Per-robot loop delay in half samples, and the state predicted past it.

    ``theta`` ``(N, 6)``, ``a`` ``(N,)``: the controller's model; ``t0``: the sample time;
    ``max_delay``: the longest delay considered, in samples. Each sample: :meth:`observe` the
    new measured state, :meth:`predict` the state at the time the next command will act, then
    tell :meth:`sent` the command issued.
    """

    def __init__(self, theta: FloatArray, a: FloatArray, t0: float, *, max_delay: float = 2.0,
                 forget: float = 0.95, disturbance_gain: float = 0.2,
                 ramp: FloatArray | None = None) -> None:
        self.theta = np.asarray(theta, float)
        self._th = tuple(self.theta[..., i] for i in range(6))
        self.a = np.asarray(a, float)
        self.t0 = float(t0)
        self.max_half = int(round(2 * max_delay))
        self.forget = float(forget)
        n = len(self.a)
        self.score = np.zeros((n, self.max_half + 1))
        self.half_delay = np.zeros(n, dtype=int)
        #: model-error estimate (du, dw) of eq. (1), m/s² and rad/s²: what the measured
        #: accelerations show beyond the model's (a robot heavier than its theta says…)
        self.disturbance = np.zeros((n, 2))
        self.disturbance_gain = float(disturbance_gain)
        # commands by sample index, newest last; index -1 - j is the command of sample k-1-j
        self._sent: list[FloatArray] = [np.zeros((n, 2))] * (self.max_half // 2 + 2)
        self._sent_lists: list[list[list[float]]] | None = None  # self._sent as floats
        self._acting_cache: dict[int, list[tuple[float, float]]] = {}
        #: theta of each robot as floats, (N, 6)
        self._theta_rows = np.broadcast_to(self.theta, (n, 6)).tolist()
        self._previous: FloatArray | None = None
        #: the firmware's ramp rates (N, 2), m/s^2 and rad/s^2, or None for commands that act
        #: at once
        self.ramp = None if ramp is None else np.broadcast_to(np.asarray(ramp, float), (n, 2))
        self._ramp_floats = (None if self.ramp is None
                             else np.maximum(self.ramp, 1e-12).tolist())

    @property
    def delay(self) -> FloatArray:
        """The estimated delay of each robot, in samples."""
        return self.half_delay / 2.0

    def _acting(self, half_from_now: int, h: int) -> FloatArray:
        """The command acting ``half_from_now`` half samples after the latest sample, if the
        delay is ``h`` half samples (negative: in the interval before the latest sample)."""
        # The command acting at t_k + m*T0/2 was sent at sample floor(k + (m - h)/2); the
        # newest entry is that of sample k - 1.
        j = len(self._sent) + (half_from_now - h) // 2
        cmd = self._sent[j]
        if self.ramp is None:
            return cmd
        # The firmware does not jump to a new command: it ramps its setpoint there at its
        # acceleration (the controller sizes each change to at most a sample of the ramp). A
        # change of a whole ramp-sample therefore acts, on average, half a sample late, which
        # an estimator blind to the ramp scores as half a sample of latency (it did, on every
        # start-up and stop, and kept it for about 15 s). The half-step's mean setpoint:
        before = self._sent[j - 1] if j > 0 else cmd
        step = cmd - before
        size = np.abs(step)
        half = self.t0 / 2
        s0 = ((half_from_now - h) % 2) * half
        s1 = s0 + half
        rate = np.maximum(self.ramp, 1e-12)
        done = np.clip(size / rate, s0, s1)  # when the setpoint gets there, within [s0, s1]
        # mean over [s0, s1] of min(rate * s, size), s the time since the command arrived
        covered = (rate * (done * done - s0 * s0) / 2 + size * (s1 - done)) / half
        return before + np.sign(step) * covered

    def _acting_floats(self, late: int) -> list[tuple[float, float]]:
        """:meth:`_acting` as ``[robot] -> (uc, wc)`` for ``late`` = half_from_now - h
        (all it depends on), in Python floats: the same arithmetic, operation by operation (a
        handful of robots and candidates is scalar work, cheaper than the small arrays it ran
        on). Kept until the next command is sent: the candidates share them."""
        row = self._acting_cache.get(late)
        if row is not None:
            return row
        sent = self._sent_lists
        if sent is None:
            sent = self._sent_lists = [c.tolist() for c in self._sent]
        j = len(sent) + late // 2
        cmd = sent[j]
        ramp = self._ramp_floats
        if ramp is None:
            row = [(c[0], c[1]) for c in cmd]
        else:
            before = sent[j - 1] if j > 0 else cmd
            half = self.t0 / 2
            s0 = (late % 2) * half
            s1 = s0 + half
            row = []
            for c, b, r in zip(cmd, before, ramp, strict=True):
                pair = []
                for k in (0, 1):
                    step = c[k] - b[k]
                    size = abs(step)
                    rate = r[k]
                    done = min(max(size / rate, s0), s1)
                    covered = (rate * (done * done - s0 * s0) / 2 + size * (s1 - done)) / half
                    sign = 1.0 if step > 0 else (-1.0 if step < 0 else 0.0)
                    pair.append(b[k] + sign * covered)
                row.append((pair[0], pair[1]))
        self._acting_cache[late] = row
        return row

    def observe(self, state: FloatArray) -> FloatArray:
        """Score the candidate delays against the newly measured ``state`` ``(N, 5)``."""
        s = np.asarray(state, float)
        if self._previous is not None:
            # From the previous sample (half-steps -2 and -1 before now) with each candidate's
            # commands: per robot and candidate, in Python floats (scalar work; the figures
            # are those of the array version, operation by operation).
            half = self.t0 / 2
            acting = [[self._acting_floats(m - h) for h in range(self.max_half + 1)]
                      for m in (-2, -1)]
            n_cand = self.max_half + 1
            prev = self._previous.tolist()
            meas = s.tolist()
            dist = self.disturbance.tolist()
            forget = self.forget
            score = self.score.tolist()
            reach: list[list[tuple[float, float]]] = []
            for i, (th, a) in enumerate(zip(self._theta_rows, self.a.tolist(), strict=True)):
                du, dw = dist[i]
                u0, w0 = prev[i][3], prev[i][4]
                mu, mw = meas[i][3], meas[i][4]
                row = score[i]
                ends = []
                for h in range(n_cand):
                    u, w = u0, w0
                    for cmds in acting:
                        uc, wc = cmds[h][i]
                        u, w = _velocity_step_float(u, w, uc, wc, th, half, du, dw)
                    eu = u - mu
                    ew = a * (w - mw)
                    row[h] = forget * row[h] + (eu * eu + ew * ew)
                    ends.append((u, w))
                reach.append(ends)
            self.score = np.array(score)
            # Prefer the shorter delay unless a longer one explains the data clearly better.
            self.half_delay = np.argmin(self.score * (1.0 + 0.05 * np.arange(n_cand)), axis=1)
            # What the best candidate still misses is model error: integrate it (an observer).
            best = np.array([reach[i][h] for i, h in enumerate(self.half_delay.tolist())])
            surprise = (s[:, 3:5] - best) / self.t0
            self.disturbance += self.disturbance_gain * surprise
        self._previous = s
        return self.delay

    def predict(self, state: FloatArray, half_delay: int) -> FloatArray:
        """``state`` advanced ``half_delay`` half samples by the commands on their way."""
        s = np.asarray(state, float)
        half = self.t0 / 2
        delta = self._delta()
        for m in range(half_delay):
            s = M.step(s, np.array(self._acting_floats(m - half_delay)), self.theta, self.a,
                       half, delta, max_substep=half)
        return s

    def _delta(self) -> FloatArray:
        """The disturbance as eq. (1)'s delta (dx, dy, du, dw)."""
        d = np.zeros((len(self.a), 4))
        d[:, 2:] = self.disturbance
        return d

    def sent(self, uc: FloatArray, wc: FloatArray) -> None:
        """The command issued at this sample."""
        self._sent = self._sent[1:] + [np.stack([np.asarray(uc, float),
                                                 np.asarray(wc, float)], axis=-1)]
        self._sent_lists = None
        self._acting_cache = {}


def _velocity_step_float(u: float, w: float, uc: float, wc: float, th: list[float], dt: float,
                         du: float, dw: float) -> tuple[float, float]:
    """One RK4 step of eq. (1)'s velocity rows alone (they do not depend on the pose), for one
    robot and candidate in Python floats."""
    t1, t2, t3, t4, t5, t6 = th
    a_u = (t3 * w * w - t4 * u + uc) / t1 + du
    a_w = (-t5 * u * w - t6 * w + wc) / t2 + dw
    u1, w1 = u + 0.5 * dt * a_u, w + 0.5 * dt * a_w
    b_u = (t3 * w1 * w1 - t4 * u1 + uc) / t1 + du
    b_w = (-t5 * u1 * w1 - t6 * w1 + wc) / t2 + dw
    u2, w2 = u + 0.5 * dt * b_u, w + 0.5 * dt * b_w
    c_u = (t3 * w2 * w2 - t4 * u2 + uc) / t1 + du
    c_w = (-t5 * u2 * w2 - t6 * w2 + wc) / t2 + dw
    u3, w3 = u + dt * c_u, w + dt * c_w
    d_u = (t3 * w3 * w3 - t4 * u3 + uc) / t1 + du
    d_w = (-t5 * u3 * w3 - t6 * w3 + wc) / t2 + dw
    return (u + dt / 6 * (a_u + 2 * b_u + 2 * c_u + d_u),
            w + dt / 6 * (a_w + 2 * b_w + 2 * c_w + d_w))
