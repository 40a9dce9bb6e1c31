"""Reporting a calibration: the params it yields, the YAML header, the printed table, the JSON."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from p3dx.calibration.fit import Calibration
from p3dx.control.model import THETA_PAPER
from p3dx.params import RobotParams


def theta_errors(estimate: Sequence[float], truth: Sequence[float]) -> list[float]:
    """Errors as the targets state them: relative for theta1, 2, 4, 6; absolute for 3, 5."""
    est, tru = np.asarray(estimate, float), np.asarray(truth, float)
    return [float((est[i] - tru[i]) / tru[i]) if i in (0, 1, 3, 5) else float(est[i] - tru[i])
            for i in range(6)]


def calibrated_params(base: RobotParams, cal: Calibration) -> RobotParams:
    """``base`` with the identified theta and its standard errors."""
    return base.replace(theta=tuple(float(v) for v in cal.theta),
                        theta_std=tuple(float(v) for v in cal.stderr))


def yaml_comment(cal: Calibration, *, when: str, excitation_s: float | None = None) -> str:
    """The header a calibrated params file carries: method, data, residuals, validation."""
    v = cal.validation
    lines = [
        f"theta identified by p3dx calibrate, {when}, robot {cal.robot}"
        + (f", from {cal.source}" if cal.source else ""),
        "method: output-error least squares on eq. (1)'s u and omega rows from the SIP "
        "velocities (p3dx.control.model.fit_theta),",
        "  inputs = the firmware's shaped setpoints: VEL/RVEL as sent, ramped at the working "
        f"accelerations ({cal.accelerations[0]:g} m/s^2, "
        f"{math.degrees(cal.accelerations[2]):.4g} deg/s^2 at the last command),",
        f"  command latency {cal.latency_s * 1000:.1f} ms "
        f"({'estimated' if cal.latency_estimated else 'given'}), SIP cycle "
        f"{cal.dt * 1000:.2f} ms" + (f", excitation {excitation_s:.1f} s" if excitation_s else ""),
        f"fit: {cal.fit.samples} samples ({cal.fit.samples * cal.dt:.1f} s), residual RMS "
        f"u {cal.fit.rms_u * 1000:.2f} mm/s, omega {math.degrees(cal.fit.rms_w):.2f} deg/s",
        f"held out ({cal.holdout}): {len(v.t)} samples ({len(v.t) * cal.dt:.1f} s), "
        f"simulated vs measured R^2 u {v.r2_u:.4f}, omega {v.r2_w:.4f}; RMS "
        f"u {v.rms_u * 1000:.2f} mm/s, omega {math.degrees(v.rms_w):.2f} deg/s",
        "theta_std: standard errors of the fit (white-noise assumption: optimistic if the "
        "robot has process noise)",
    ]
    return "\n".join(lines)


def format_report(cal: Calibration, *, nominal: Sequence[float] = THETA_PAPER,
                  truth: Sequence[float] | None = None,
                  excitation_s: float | None = None) -> str:
    """A human-readable table of the result."""
    # "vs nominal": how far each estimate is from the nominal theta, said rather than left to
    # the reader (a mission's log can move the small coupling terms θ3, θ5 by tens of %)
    head = f"  {'':8}{'nominal':>13}{'estimate':>13}{'std err':>11}{'vs nominal':>12}"
    if truth is not None:
        head += f"{'true':>13}{'error':>10}"
        errs = theta_errors(cal.theta, truth)
    out = [f"theta of {cal.robot}" + (f" from {cal.source}" if cal.source else ""), head]
    for i in range(6):
        off = (f"{100 * (cal.theta[i] / nominal[i] - 1):>+11.1f}%"  # + : larger in size
               if nominal[i] else f"{'-':>12}")
        row = (f"  theta{i + 1:<3}{nominal[i]:>13.6g}{cal.theta[i]:>13.6g}"
               f"{cal.stderr[i]:>11.2g}{off}")
        if truth is not None:
            e = errs[i]
            row += f"{truth[i]:>13.6g}" + (f"{e * 100:>9.2f}%" if i in (0, 1, 3, 5)
                                           else f"{e:>+10.5f}")
        out.append(row)
    v = cal.validation
    tail = [
        f"  fit: {cal.fit.samples} samples, residual RMS u {cal.fit.rms_u * 1000:.2f} mm/s, "
        f"omega {math.degrees(cal.fit.rms_w):.2f} deg/s; command latency "
        f"{cal.latency_s * 1000:.1f} ms ({'estimated' if cal.latency_estimated else 'given'})",
    ]
    if cal.naive is not None:
        tail.append(f"  (ignoring the firmware ramps: RMS u {cal.naive.rms_u * 1000:.2f} mm/s, "
                    f"omega {math.degrees(cal.naive.rms_w):.2f} deg/s)")
    tail.append(f"  held out ({cal.holdout}, {len(v.t) * cal.dt:.1f} s): R^2 u {v.r2_u:.4f}, "
                f"omega {v.r2_w:.4f}; RMS u {v.rms_u * 1000:.2f} mm/s, "
                f"omega {math.degrees(v.rms_w):.2f} deg/s")
    if excitation_s is not None:
        tail.append(f"  excitation: {excitation_s:.1f} s")
    if cal.missing:
        tail.append(f"  {cal.missing} missing SIPs were interpolated")
    return "\n".join(out + tail)


def result_json(cal: Any, res: dict[str, Any], out_path: str) -> dict[str, Any]:
    """A calibration as one JSON object (``p3dx calibrate --json``): θ, their errors, the fit
    and the held-out validation, where the data came from."""

    v = cal.validation
    d: dict[str, Any] = {
        "robot": cal.robot, "source": res["kind"], "theta": cal.theta.tolist(),
        "theta_std": cal.stderr.tolist(), "nominal": list(res["params"].theta),
        "latency_ms": cal.latency_s * 1000, "latency_estimated": cal.latency_estimated,
        "sip_cycle_s": cal.dt,
        "fit": {"samples": cal.fit.samples, "rms_u_mps": cal.fit.rms_u,
                "rms_w_radps": cal.fit.rms_w},
        "naive_fit": None if cal.naive is None else {
            "theta": cal.naive.theta.tolist(), "rms_u_mps": cal.naive.rms_u,
            "rms_w_radps": cal.naive.rms_w},
        "validation": {"holdout": cal.holdout, "samples": len(v.t), "r2_u": v.r2_u,
                       "r2_w": v.r2_w, "rms_u_mps": v.rms_u, "rms_w_radps": v.rms_w},
        "excitation_s": res["excitation_s"], "missing_sips": cal.missing,
        "out": out_path, "log": res["log"],
    }
    if res["truth"] is not None:
        d["true_theta"] = [float(x) for x in res["truth"]]
        d["errors"] = theta_errors(cal.theta, res["truth"])
    return d
