"""A run's figures in words: the table ``p3dx run`` and ``p3dx fleet start`` print."""

from __future__ import annotations

import math
from typing import Any

from p3dx.control.metrics import STARTUP_S
from p3dx.control.mission import Mission

__all__ = ["report_lines", "versus_paper"]


def _fmt(value: Any, digits: int = 1) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f}"


def versus_paper(paper: float, ss: float | None) -> str:
    """How our error compares with the paper's, in words that hold for every ratio."""
    if ss is None or not math.isfinite(ss):
        return ""
    if ss <= 0:
        return ", below what the log resolves"
    ratio = paper / ss
    if ratio >= 2:
        return f", {ratio:.0f} times smaller"
    if ratio > 1:
        return f", {100 * (1 - ss / paper):.0f} % smaller"
    if ratio == 1:
        return ", the same as the paper's"
    return f", {ss / paper:.1f} times the paper's: not better"


def report_lines(mission: Mission, metrics: dict[str, Any], kind: str,
                 info: dict[str, Any]) -> list[str]:
    """The figures of a run, as ``p3dx run`` prints them: one line per robot and the paper's
    figure beside ours."""
    c = mission.controller
    # A run too short for a steady state (a test, --duration) is measured over the moving
    # samples of its second half (control.metrics.steady_windows): its figures are not the
    # steady state's, so the columns do not say "ss" and nothing is compared with the paper.
    fallback = bool(metrics.get("steady_fallback"))
    lines = [
        f"mission {mission.name}: {mission.description}",
        f"  {mission.n_robots} robots, {kind}, law {c.law} (kx {c.kx}, ky {c.ky}, ku {c.ku}, "
        f"kw {c.kw}), {mission.duration_s:g} s in {info.get('wall_s', 0):.1f} s wall",
    ]
    if fallback:
        lines += [f"  no steady state in this run ({mission.duration_s:g} s: the start-up alone "
                  f"is {STARTUP_S:g} s, and each stop or",
                  "  formation change has its settle time); the figures below are over the "
                  "moving samples",
                  "  of its second half, not a steady state"]
    lines += [
        f"  {'robot':<8}{'max' if fallback else 'ss max':>9}{'rms':>8}{'alpha max':>11}{'l max':>8}"
        f"{'hold':>8}{'heading':>9}{'converge':>10}",
        f"  {'':<8}{'mm':>9}{'mm':>8}{'deg':>11}{'mm':>8}{'mm':>8}{'deg':>9}{'s':>10}",
    ]
    for name, r in metrics["robots"].items():
        lines.append(f"  {name:<8}{_fmt(r.get('ss_max_mm')):>9}{_fmt(r.get('rms_mm')):>8}"
                     f"{_fmt(r.get('ss_alpha_max_deg'), 2):>11}{_fmt(r.get('ss_l_max_mm')):>8}"
                     f"{_fmt(r.get('hold_max_mm')):>8}"
                     f"{_fmt(r.get('final_heading_error_deg'), 2):>9}"
                     f"{_fmt(r.get('t_converge_s')):>10}")
    lines.append(f"  {'all':<8}{_fmt(metrics['ss_max_mm']):>9}{_fmt(metrics['rms_mm']):>8}"
                 f"{'':>11}{'':>8}{_fmt(metrics['hold_max_mm']):>8}"
                 f"{_fmt(metrics['final_heading_error_deg'], 2):>9}"
                 f"{_fmt(metrics['t_converge_s']):>10}")
    paper = mission.paper_error_mm
    if paper is not None and fallback:
        lines.append(f"  paper: largest |ex|, |ey| after convergence < {paper:g} mm; not compared:"
                     " no steady state here")
    elif paper is not None:
        ss = metrics["ss_max_mm"]
        lines.append(f"  paper: largest |ex|, |ey| after convergence < {paper:g} mm; "
                     f"here {_fmt(ss)} mm{versus_paper(paper, ss)}")
    delay = info.get("loop_latency_s")
    if delay is not None:
        lines.append("  loop latency as the controller estimates it (ms): "
                     + "  ".join(f"{n} {1000 * d:.0f}"
                                 for n, d in zip(metrics["robots"], delay, strict=False)))
    if info.get("misses"):
        lines.append(f"  {info['misses']} control steps ran without a fresh SIP from every "
                     "robot")
    return lines
