"""Faults of an emulated robot: on its link (both directions) and in the robot itself.

`Faults` is what a world file's ``faults:`` mapping becomes; it validates itself however it is
made, and every error names the field and what was expected.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from p3dx.errors import InputError

__all__ = ["Faults", "WorldError"]


class WorldError(InputError):
    """A bad world file or robot/fault value: says where and what was expected."""


def _number(value: object, where: str, lo: float | None = None, hi: float | None = None,
            what: str = "a number") -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise WorldError(f"{where}: expected {what}, got {value!r}")
    v = float(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise WorldError(f"{where}: expected {what}, got {value!r}")
    return v


def _numbers(value: object, n: int, where: str, what: str) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or len(value) != n:
        raise WorldError(f"{where}: expected {what}, got {value!r}")
    return tuple(_number(v, f"{where}[{k}]") for k, v in enumerate(value))


@dataclass(frozen=True)
class Faults:
    """Faults of one robot. Link faults act on both directions of its link.

    ``drop_p``: probability that a byte is lost; ``flip_p``: that one of its bits flips;
    ``latency_s``: delivery delay each way; ``sever_at_s`` / ``sever_for_s``: the link carries
    nothing from that time on, for that long (None: for good). Robot faults: ``pause`` =
    (start_s, duration_s) without SIPs; ``slip``: fraction of the wheel motion lost (the truth
    moves less than the odometry says); ``delta``: constant (dx, dy, du, dw) of eq. (1);
    ``odom_noise``: relative standard deviation of each wheel's measured distance;
    ``velocity_noise_mps``: noise on the SIP wheel velocities; ``theta_scale``: a factor (or six)
    on the robot's theta, for robustness tests. Times are from the world's start.

    ``usb_latency_ms``: a USB serial adapter between the client and the robot's serial line,
    with an FTDI chip's latency timer of that period (16 ms is FTDI's default, 1 ms with the
    Linux ``low_latency`` flag; 0: no adapter). A number acts on both directions (pessimistic);
    a pair is ``[to_client_ms, to_robot_ms]`` (an FTDI chip times only what it receives from
    the robot: ``[16, 0]``). Serial links only matter here; see `p3dx.emulator.pacing`.
    """

    drop_p: float = 0.0
    flip_p: float = 0.0
    latency_s: float = 0.0
    sever_at_s: float | None = None
    sever_for_s: float | None = None
    pause: tuple[float, float] | None = None
    slip: float = 0.0
    delta: tuple[float, float, float, float] | None = None
    odom_noise: float = 0.0
    velocity_noise_mps: float = 0.0
    theta_scale: float | tuple[float, ...] = 1.0
    usb_latency_ms: float | tuple[float, float] = 0.0

    def __post_init__(self) -> None:
        # Validate whatever way the object was made (from YAML or in code).
        checked = Faults._check(dict((f.name, getattr(self, f.name)) for f in fields(self)),
                                "faults")
        for k, v in checked.items():
            object.__setattr__(self, k, v)

    @property
    def link_faults(self) -> bool:
        return bool(self.drop_p or self.flip_p or self.latency_s or self.sever_at_s is not None
                    or any(self.usb_latency_s))

    @property
    def usb_latency_s(self) -> tuple[float, float]:
        """The adapter's timer period (to the client, to the robot), seconds (0: none)."""
        v = self.usb_latency_ms
        pair = v if isinstance(v, tuple) else (v, v)
        return (pair[0] / 1000.0, pair[1] / 1000.0)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | None, where: str = "faults") -> Faults:
        if data is None:
            return cls()
        if not isinstance(data, Mapping):
            raise WorldError(f"{where}: expected a mapping of fault settings, got {data!r}")
        names = [f.name for f in fields(cls)]
        for key in data:
            if key not in names:
                raise WorldError(f"{where}: unknown fault {key!r} (known: {', '.join(names)})")
        return cls(**cls._check(dict(data), where))

    @staticmethod
    def _check(d: dict[str, Any], where: str) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in d.items():
            w = f"{where}.{key}"
            if key in ("drop_p", "flip_p"):
                out[key] = _number(value, w, 0.0, 1.0, "a probability in [0, 1]")
            elif key in ("latency_s", "odom_noise", "velocity_noise_mps"):
                out[key] = _number(value, w, 0.0, None, "a number >= 0")
            elif key in ("sever_at_s", "sever_for_s"):
                out[key] = None if value is None else _number(value, w, 0.0, None,
                                                              "a time >= 0 (s) or null")
            elif key == "slip":
                out[key] = _number(value, w, 0.0, 0.99, "a fraction in [0, 0.99]")
            elif key == "pause":
                if value is None:
                    out[key] = None
                else:
                    if isinstance(value, Mapping):
                        value = [value.get("start_s"), value.get("duration_s")]
                    start, dur = _numbers(value, 2, w, "[start_s, duration_s]")
                    if start < 0 or dur < 0:
                        raise WorldError(f"{w}: expected times >= 0, got {value!r}")
                    out[key] = (start, dur)
            elif key == "delta":
                out[key] = None if value is None else _numbers(value, 4, w, "[dx, dy, du, dw]")
            elif key == "usb_latency_ms":
                what = "a timer period in [0, 255] ms or [to_client_ms, to_robot_ms]"
                if isinstance(value, list | tuple):
                    pair = _numbers(value, 2, w, what)
                    if not all(0.0 <= v <= 255.0 for v in pair):
                        raise WorldError(f"{w}: expected {what}, got {value!r}")
                    out[key] = pair
                else:
                    out[key] = _number(value, w, 0.0, 255.0, what)
            elif key == "theta_scale":
                if isinstance(value, list | tuple):
                    scale = _numbers(value, 6, w, "a factor or six factors")
                    bad = [s for s in scale if s <= 0]
                else:
                    scale = _number(value, w, what="a factor > 0 or six factors")
                    bad = [scale] if scale <= 0 else []
                if bad:
                    raise WorldError(f"{w}: expected factors > 0, got {value!r}")
                out[key] = scale
            else:
                out[key] = value
        return out
