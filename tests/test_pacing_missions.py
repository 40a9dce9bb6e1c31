"""The paper's missions on real cable timing: serial lines at 9600 / 38400 baud, a USB adapter's
16 ms latency timer. Lock-step runs model the wire times exactly (virtual time); one short run
in real time over paced pseudo-terminals checks that the two agree."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from p3dx.control.mission import mission_metrics
from p3dx.paths import fixture
from p3dx.tools import run as run_tool


def _args(mission: str, **extra: object) -> argparse.Namespace:
    ns = argparse.Namespace(mission=str(fixture("missions", f"{mission}.yaml")), robot=[],
                            realtime=False, log=None, plot=None, json=True, law=None,
                            robust=False, duration=None, params=None, serial=False,
                            no_hostbaud=False, usb_latency_ms=None)
    for key, value in extra.items():
        setattr(ns, key, value)
    return ns


def _run(args: argparse.Namespace) -> tuple[dict, dict, str]:
    mission = run_tool.resolve_mission(args)
    result, kind = run_tool.execute(mission, args, progress=False)
    return mission_metrics(mission, result.record, result.names), result.info, kind


@pytest.mark.parametrize("robust", [False, True])
def test_line_at_38400_through_a_16_ms_adapter_holds_the_targets(robust: bool) -> None:
    m, info, kind = _run(_args("exp-line", usb_latency_ms=16.0, robust=robust, duration=25.0))
    assert "serial lines at 38400 baud (HOSTBAUD), USB adapter 16 ms" in kind
    assert m["ss_max_mm"] < (40.0 if robust else 5.0), m


def test_fixed_point_at_38400_through_a_16_ms_adapter_holds_position_and_heading() -> None:
    m, _, _ = _run(_args("exp-fixed-point", usb_latency_ms=16.0))
    assert m["ss_max_mm"] < 5.0, m
    assert m["hold_max_mm"] < 15.0 and m["final_heading_error_deg"] < 2.0, m


def test_the_latency_estimator_sees_the_cable_at_9600_with_a_16_ms_adapter() -> None:
    # SIP (~50 bytes: 52 ms) + up to 16 ms in the adapter + VEL/RVEL (19 ms) + up to 16 ms:
    # about one sample from a SIP's measurement to its command acting. On TCP: none.
    # The estimate moves in half samples and, where the data hardly tell two candidates apart,
    # may sit half a sample off on either link: compare the two links robot by robot.
    slow, info, _ = _run(_args("exp-line", no_hostbaud=True, usb_latency_ms=16.0,
                               duration=25.0))
    assert slow["ss_max_mm"] < 5.0, slow
    _, fast, _ = _run(_args("exp-line", duration=15.0))
    assert max(fast["loop_latency_s"]) <= 0.05, fast
    for cable, tcp in zip(info["loop_latency_s"], fast["loop_latency_s"], strict=True):
        assert 0.05 <= cable - tcp + 1e-9 and cable <= 0.2, (info, fast)


def test_realtime_paced_ptys_at_38400_with_a_16_ms_adapter_agree_with_lockstep() -> None:
    lock, _, _ = _run(_args("exp-line", duration=12.0, usb_latency_ms=16.0))
    real, _, kind = _run(_args("exp-line", duration=12.0, usb_latency_ms=16.0, realtime=True))
    assert "pseudo-terminals at 38400 baud (HOSTBAUD), USB adapter 16 ms" in kind
    assert real["ss_max_mm"] < 5.0, real
    assert abs(real["ss_max_mm"] - lock["ss_max_mm"]) < 3.0
    for name in ("r2", "r3"):
        assert real["robots"][name]["t_converge_s"] == pytest.approx(
            lock["robots"][name]["t_converge_s"], abs=1.0)
    assert np.isfinite(real["rms_mm"])
