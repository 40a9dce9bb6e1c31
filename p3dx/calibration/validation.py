"""Validation: the fitted model, simulated free from the commands alone, against the
measured velocities of a block of samples (R² and RMS per row)."""

from __future__ import annotations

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
