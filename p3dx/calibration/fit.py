"""The fit of theta1..theta6 to a `Recording` (`calibrate`).

The inputs are the firmware's shaped setpoints weighted by the first-order kernel (iterated
with the fitted theta), the outputs the SIP velocities; `p3dx.control.model.fit_theta` does
output-error least squares on eq. (1)'s u and w rows. SIP measurement times are regularised
from the sequence numbers; the command latency is given or found by minimising the residual.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from p3dx.calibration.errors import CalibrationError
from p3dx.calibration.ramps import (
    RampLimits,
    Shaped,
    effective_inputs,
    shaped_setpoints,
    simulate_velocities,
)
from p3dx.calibration.recording import Recording
from p3dx.calibration.validation import Validation, trust_problems
from p3dx.control.model import ThetaFit, fit_theta
from p3dx.params import RobotParams

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Calibration:
    """Result of `calibrate`."""

    theta: FloatArray
    stderr: FloatArray
    fit: ThetaFit
    naive: ThetaFit | None  # the same fit with the raw commands as steps (ramps ignored)
    latency_s: float
    latency_estimated: bool
    dt: float
    limits: RampLimits  # the firmware's at the start of the recording
    accelerations: tuple[float, float, float, float]  # in force at the last motion command
    validation: Validation  # the held-out block
    in_sample: Validation  # the identification block, simulated the same way
    holdout: str  # how the held-out block was chosen
    robot: str
    source: str
    missing: int  # SIPs missing from the sequence (filled by interpolation)
    kernel_rounds: int

    def trust_problems(self, nominal: Sequence[float]) -> list[str]:
        """Why this theta cannot be written as the robot's (see
        `p3dx.calibration.validation.trust_problems`); empty when it can."""
        return trust_problems(self.theta, self.stderr, nominal, self.validation)


#: how many SIPs a shift of their arrival times must last to be a jump of the SIP clock
JUMP_PERSISTS_SIPS = 10


def _sip_times(rec: Recording) -> tuple[FloatArray, float, float]:
    """Measurement times on the arrival clock: ``t0 + T*seq``, T from a line fit, t0 from the
    earliest arrivals (delays only add). Raises if the SIP clock jumps (a reconnection)."""
    seq = rec.seq.astype(float)
    if len(seq) < 20:
        raise CalibrationError(f"{rec.source or rec.robot}: only {len(seq)} SIPs; "
                               "need at least 20")
    slope, _ = np.polyfit(seq, rec.t, 1)
    t0 = float(np.min(rec.t - slope * seq))
    resid = rec.t - (t0 + slope * seq)
    # A late SIP (a busy client, a loaded computer) is a delay that the next ones no longer
    # have; a jump of the SIP clock (a reconnection, a restarted robot) stays. So the lateness
    # that counts at each SIP is the least of it and the next ones' (about a second of SIPs).
    run = min(JUMP_PERSISTS_SIPS, len(resid))
    windows = np.lib.stride_tricks.sliding_window_view(resid, run)
    lasting = windows.min(axis=1)
    worst = int(np.argmax(lasting))
    if lasting[worst] > 0.5 * slope:
        raise CalibrationError(
            f"{rec.source or rec.robot}: the SIP timing jumps by {lasting[worst] * 1000:.0f} ms "
            f"at t = {rec.t[worst] - rec.t[0]:.1f} s (SIP {rec.seq[worst]}): the link was "
            "interrupted or the robot restarted; calibrate from an uninterrupted run")
    return t0 + slope * seq, float(slope), t0


def _fill(rec: Recording) -> tuple[Recording, int]:
    """Make the sequence contiguous: missing SIPs get interpolated values (counted)."""
    seq = rec.seq
    keep = np.append(np.diff(seq) > 0, True)
    if not np.all(keep):
        rec = _select(rec, keep)
        seq = rec.seq
    full = np.arange(seq[0], seq[-1] + 1)
    missing = len(full) - len(seq)
    if missing == 0:
        return rec, 0
    if missing > 0.02 * len(full):
        raise CalibrationError(f"{rec.source or rec.robot}: {missing} of {len(full)} SIPs are "
                               "missing (more than 2 %); the link was too lossy")
    s = seq.astype(float)

    def fill(v: FloatArray) -> FloatArray:
        return np.interp(full, s, v)

    enabled = np.interp(full, s, rec.enabled.astype(float)) > 0.999
    return Recording(rec.robot, fill(rec.t), full.astype(np.int64), fill(rec.x), fill(rec.y),
                     fill(np.unwrap(rec.yaw)), fill(rec.v), fill(rec.w), enabled, rec.commands,
                     rec.config, rec.subtype, rec.markers, rec.source), missing


def _select(rec: Recording, mask: NDArray[np.bool_]) -> Recording:
    return Recording(rec.robot, rec.t[mask], rec.seq[mask], rec.x[mask], rec.y[mask],
                     rec.yaw[mask], rec.v[mask], rec.w[mask], rec.enabled[mask], rec.commands,
                     rec.config, rec.subtype, rec.markers, rec.source)


def _windows(rec: Recording, holdout_fraction: float) -> tuple[slice, slice, str]:
    """Sample slices (identification, validation) and a description of the hold-out."""
    seq = rec.seq
    on = np.flatnonzero(rec.enabled)
    if len(on) == 0:
        raise CalibrationError(f"{rec.source or rec.robot}: the motors were never enabled")
    lo = int(on[0])
    off_after = np.flatnonzero(~rec.enabled[lo:])
    end = lo + int(off_after[0]) if len(off_after) else len(seq)
    val = [m for m in rec.markers if m.kind == "validate"]
    if val:
        first = min(m.seq for m in val)
        later = [m.seq for m in rec.markers if m.seq > first and m.kind != "validate"]
        last = min(later) if later else int(seq[-1]) + 1
        a = int(np.searchsorted(seq, first))
        b = int(np.searchsorted(seq, last))
        a, b = max(a, lo), min(b, end)
        if b - a >= 20 and a - lo >= 40:
            return slice(lo, a), slice(a, b), "the run's validation segments"
    n = end - lo
    cut = lo + int(round(n * (1.0 - holdout_fraction)))
    return slice(lo, cut), slice(cut, end), f"the last {holdout_fraction:.0%} of the samples"


def _fit_once(rec: Recording, tm: FloatArray, dt: float, window: slice, limits: RampLimits,
              latency: float, kernel_theta: Sequence[float], iterations: int = 30,
              steps: bool = False) -> tuple[ThetaFit, Shaped]:
    shaped = shaped_setpoints(rec.commands, limits, latency, t_end=float(tm[-1]) + dt,
                              ramps=not steps)
    th = kernel_theta
    starts = tm[window]
    uc = effective_inputs(shaped.tu, shaped.vu, starts, dt, th[3] / th[0])
    wc = effective_inputs(shaped.tw, shaped.vw, starts, dt, th[5] / th[1])
    try:
        fit = fit_theta(uc, wc, rec.v[window], rec.w[window], dt, iterations=iterations)
    except ValueError as exc:
        raise CalibrationError(f"{rec.source or rec.robot}: {exc}") from None
    return fit, shaped


def _cost(fit: ThetaFit, rec: Recording, window: slice) -> float:
    vu = float(np.var(rec.v[window])) or 1.0
    vw = float(np.var(rec.w[window])) or 1.0
    return fit.rms_u ** 2 / vu + fit.rms_w ** 2 / vw


def _estimate_latency(cost: Callable[[float], float], max_latency_s: float) -> float:
    """The latency in [0, max] that minimises ``cost``: a grid every 10 ms, then
    golden-section search between the best point's neighbours (to about 0.2 ms)."""
    grid = np.linspace(0.0, max_latency_s, max(3, round(max_latency_s / 0.01) + 1))
    costs = [cost(float(L)) for L in grid]
    i = int(np.argmin(costs))
    lo, hi = float(grid[max(i - 1, 0)]), float(grid[min(i + 1, len(grid) - 1)])
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = cost(a), cost(b)
    while hi - lo > 2e-4:
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = cost(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = cost(b)
    best, best_cost = (a, fa) if fa < fb else (b, fb)
    return best if best_cost < costs[i] else float(grid[i])


def _initial_limits(rec: Recording, params: RobotParams) -> RampLimits:
    if rec.config is not None:
        return RampLimits.from_config(rec.config, params)
    return RampLimits.from_params(params)


def calibrate(rec: Recording, params: RobotParams, *, latency_s: float | None = None,
              holdout_fraction: float = 0.25, max_latency_s: float = 0.2,
              kernel_rounds: int = 4) -> Calibration:
    """Fit theta to ``rec`` (see the module docstring) and validate it on held-out data.

    ``params``: the robot's parameters (nominal theta for the first kernel, FLASH defaults
    when the recording has no CONFIG packet). ``latency_s``: delay from a command's write to
    its effect, relative to the SIP measurement grid; None estimates it in
    [0, ``max_latency_s``] by the residual. Held out: the run's validation segments if the
    recording has markers, else the last ``holdout_fraction`` of the samples.
    """
    rec, missing = _fill(rec)
    tm, dt, _ = _sip_times(rec)
    fit_w, val_w, holdout = _windows(rec, holdout_fraction)
    if fit_w.stop - fit_w.start < 40 or val_w.stop - val_w.start < 20:
        raise CalibrationError(f"{rec.source or rec.robot}: too little data with the motors on "
                               f"({fit_w.stop - fit_w.start} samples to fit, "
                               f"{val_w.stop - val_w.start} to validate)")
    limits = _initial_limits(rec, params)
    u_fit, w_fit = rec.v[fit_w], rec.w[fit_w]
    if np.std(u_fit) < 0.02 or np.std(w_fit) < 0.05:
        raise CalibrationError(
            f"{rec.source or rec.robot}: the data do not excite the model (std of u "
            f"{np.std(u_fit):.3f} m/s, of w {np.std(w_fit):.3f} rad/s): drive and turn "
            "with steps of both")
    theta0 = np.asarray(params.theta, dtype=float)
    t_lo, t_hi = float(tm[fit_w.start]), float(tm[val_w.stop - 1])
    odd = [t for t in shaped_setpoints(rec.commands, limits).unsupported if t_lo <= t <= t_hi]
    if odd:
        raise CalibrationError(
            f"{rec.source or rec.robot}: {len(odd)} VEL2/MOVE/HEAD commands in the data (first "
            f"at t = {odd[0] - float(tm[0]):.1f} s); the fit models VEL/RVEL only")

    estimated = latency_s is None
    if latency_s is None:
        def cost(L: float) -> float:
            try:
                return _cost(_fit_once(rec, tm, dt, fit_w, limits, L, theta0, 10)[0], rec, fit_w)
            except CalibrationError:  # a delay so wrong that the data fit no first-order model
                return math.inf

        latency_s = _estimate_latency(cost, max_latency_s)
    if not (math.isfinite(latency_s) and latency_s >= 0):
        raise CalibrationError(f"latency: expected seconds >= 0, got {latency_s!r}")

    kernel = theta0
    fit, shaped = _fit_once(rec, tm, dt, fit_w, limits, latency_s, kernel)
    rounds = 1
    for _ in range(kernel_rounds - 1):
        if np.all(np.abs(fit.theta - kernel) <= 1e-5 * np.abs(kernel) + 1e-9):
            break
        kernel = fit.theta
        fit, shaped = _fit_once(rec, tm, dt, fit_w, limits, latency_s, kernel)
        rounds += 1
    try:
        naive: ThetaFit | None = _fit_once(rec, tm, dt, fit_w, limits, latency_s, kernel,
                                           steps=True)[0]
    except CalibrationError:
        naive = None

    def sim(window: slice) -> Validation:
        n = window.stop - window.start
        us, ws = simulate_velocities(fit.theta, shaped, float(tm[window.start]), dt, n,
                                     float(rec.v[window.start]), float(rec.w[window.start]))
        return Validation(tm[window] - tm[0], rec.v[window], rec.w[window], us, ws)

    return Calibration(
        theta=fit.theta, stderr=fit.stderr, fit=fit, naive=naive, latency_s=float(latency_s),
        latency_estimated=estimated, dt=dt, limits=limits,
        accelerations=shaped.accelerations, validation=sim(val_w),
        in_sample=sim(fit_w), holdout=holdout, robot=rec.robot, source=rec.source,
        missing=missing, kernel_rounds=rounds)
