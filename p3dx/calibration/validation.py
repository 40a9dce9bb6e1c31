"""Validation: the fitted model, simulated free from the commands alone, against the
measured velocities of a block of samples (R² and RMS per row)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Validation:
    """Free-run simulation of the fitted model against measured velocities."""

    t: FloatArray
    u: FloatArray
    w: FloatArray
    u_sim: FloatArray
    w_sim: FloatArray

    @staticmethod
    def _r2(y: FloatArray, ys: FloatArray) -> float:
        tot = float(np.sum((y - y.mean()) ** 2))
        return 1.0 - float(np.sum((y - ys) ** 2)) / tot if tot > 0 else float("nan")

    @property
    def r2_u(self) -> float:
        return self._r2(self.u, self.u_sim)

    @property
    def r2_w(self) -> float:
        return self._r2(self.w, self.w_sim)

    @property
    def rms_u(self) -> float:
        return float(np.sqrt(np.mean((self.u - self.u_sim) ** 2)))

    @property
    def rms_w(self) -> float:
        return float(np.sqrt(np.mean((self.w - self.w_sim) ** 2)))

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0


# What a fit must reach before its theta is written for `p3dx run --params`. Measured on the
# emulator (θ off by ±20 %, 5 mm/s noise): a full excitation leaves standard errors of at most
# 0.2 % on θ1, θ2, θ4, θ6 and about 2 % (θ3) and 20 % (θ5) of their nominal sizes, and
# held-out R² ≥ 0.999. A log that does not excite a parameter leaves its standard error of the
# order of the parameter itself (a formation run at constant speed: θ5 ± 0.0097 against a
# nominal −0.0037), and a held-out block that does not vary has no R² at all (nan).
#: Largest standard error relative to the estimate for θ1, θ2, θ4, θ6 (the rows' gains and
#: time constants, always of order one).
MAX_RELATIVE_STDERR = 0.05
#: Largest standard error relative to the nominal size for θ3 and θ5 (small coupling terms
#: whose estimate may cross zero, so measured against the robot's nominal value).
MAX_COUPLING_STDERR = 0.5
#: Smallest held-out R² per row: below it the model does not predict the robot.
MIN_HELDOUT_R2 = 0.9

# What excites each parameter, for the message (eq. 1: u row θ1 u̇ = uc − θ4 u + θ3 ω²,
# ω row θ2 ω̇ = ωc − (θ5 u + θ6) ω).
_EXCITED_BY = (
    "steps of u", "steps of omega", "turning while driving (held circles)", "steps of u",
    "turning while driving forward and backward (held circles)", "steps of omega",
)


def trust_problems(theta: Sequence[float], stderr: Sequence[float], nominal: Sequence[float],
                   heldout: Validation) -> list[str]:
    """Why a fit's theta cannot be written as the robot's (empty when it can): each
    parameter the data do not pin down, and a held-out block the model does not predict."""
    problems = []
    for i in range(6):
        est, err, nom = float(theta[i]), float(stderr[i]), float(nominal[i])
        coupling = i in (2, 4)
        scale = abs(nom) if coupling else abs(est)
        limit = (MAX_COUPLING_STDERR if coupling else MAX_RELATIVE_STDERR) * scale
        if not (math.isfinite(est) and math.isfinite(err)) or err > limit:
            problems.append(
                f"theta{i + 1} is not excited by the data: {est:.4g} ± {err:.2g} (nominal "
                f"{nom:.4g}; needs a std err ≤ {limit:.2g}): it takes {_EXCITED_BY[i]}")
    for row, r2 in (("u", heldout.r2_u), ("omega", heldout.r2_w)):
        if not math.isfinite(r2):
            problems.append(f"held-out R² of {row} is undefined: the held-out data do not vary "
                            f"in {row}")
        elif r2 < MIN_HELDOUT_R2:
            problems.append(f"held-out R² of {row} is {r2:.3f} (< {MIN_HELDOUT_R2}): the fitted "
                            "model does not predict the robot")
    return problems
