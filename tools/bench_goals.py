"""A benchmark's goals and whether they were met, stated the same way by every ``p3dx bench``.

    goals = [Goal("decode", 221_434, ">=", 200_000, "SIPs/s")]
    for line in goal_lines(goals):
        print(line)                      # "  goal: decode >= 200,000 SIPs/s: met (221,434 SIPs/s)"
    figures |= goals_json(goals)         # {"goals": [{...}], "goals_met": true}

A benchmark without a goal (its issue asks for the figures only) passes an empty list: it
then says so, and ``goals_met`` is null.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

Comparison = Literal["<=", "<", ">=", ">"]


@dataclass(frozen=True)
class Goal:
    """``value`` (measured) against ``target``: met when ``value op target``."""

    what: str  # what was measured, e.g. "SIP -> command latency p99"
    value: float
    op: Comparison
    target: float
    unit: str  # e.g. "ms", "SIPs/s", "x real time"

    @property
    def met(self) -> bool:
        v, t = self.value, self.target
        if not math.isfinite(v):
            return False
        return {"<=": v <= t, "<": v < t, ">=": v >= t, ">": v > t}[self.op]

    def text(self) -> str:
        return (f"goal: {self.what} {self.op} {_number(self.target)} {self.unit}: "
                f"{'met' if self.met else 'NOT met'} ({_number(self.value)} {self.unit})")

    def as_json(self) -> dict[str, Any]:
        return {"what": self.what, "value": self.value, "op": self.op, "target": self.target,
                "unit": self.unit, "met": self.met}


def _number(x: float) -> str:
    if not math.isfinite(x):
        return str(x)
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    return f"{x:.3g}" if abs(x) < 10 else f"{x:.1f}".rstrip("0").rstrip(".")


def goal_lines(goals: Sequence[Goal], indent: str = "  ") -> list[str]:
    """One line per goal, then the verdict over all of them."""
    if not goals:
        return [f"{indent}goal: none set (the figures are reported, not judged)"]
    lines = [indent + g.text() for g in goals]
    if len(goals) > 1:
        missed = [g.what for g in goals if not g.met]
        lines.append(f"{indent}goals: " + ("all met" if not missed else
                                           f"NOT met: {', '.join(missed)}"))
    return lines


def goals_json(goals: Sequence[Goal]) -> dict[str, Any]:
    """The same, for ``--json``: every goal, and whether all were met (null: none set)."""
    return {"goals": [g.as_json() for g in goals],
            "goals_met": all(g.met for g in goals) if goals else None}


__all__ = ["Goal", "goal_lines", "goals_json"]
