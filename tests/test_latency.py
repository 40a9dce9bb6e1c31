"""The loop-latency estimator (control/latency.py) on the emulated firmware, through the protocol.

The firmware ramps its setpoint to a new command at its acceleration; the controller sizes each
change to at most one sample of that ramp. Such a change acts, on average, half a sample late,
and an estimator blind to the ramp read it as half a sample of latency on a link that has none
(it did on every start-up and stop; issue 10's open cases).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx.control.latency import LatencyEstimator
from p3dx.control.mission import load_mission
from p3dx.emulator import Faults
from p3dx.mission.runner import LockstepFleet
from p3dx.paths import mission_file


def _drive(latency_s: float, seconds: float = 20.0) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Three emulated robots driven through the protocol with commands that change at the
    firmware's ramp for the first 2 s (as the controller's do from rest), then wander
    smoothly; the estimates of a ramp-aware and of a ramp-blind estimator, each sample."""
    mission = load_mission(mission_file("sim-circle"))
    fleet = LockstepFleet(mission, faults=Faults(latency_s=latency_s))
    fleet.connect()
    try:
        p = fleet.params[0]
        n, t0 = len(fleet.names), mission.t0_s
        theta, a = np.tile(p.theta, (n, 1)), np.full(n, p.a_m)
        ramp = np.array(fleet.accels)
        aware = LatencyEstimator(theta, a, t0, ramp=ramp)
        blind = LatencyEstimator(theta, a, t0)
        rng = np.random.default_rng(3)
        cmd = np.zeros((n, 2))
        seen_aware, seen_blind = [], []
        for k in range(int(round(seconds / t0))):
            measured = fleet.wait_cycle().measured
            aware.observe(measured)
            blind.observe(measured)
            seen_aware.append(aware.half_delay.copy())
            seen_blind.append(blind.half_delay.copy())
            if k < 20:  # a start at the ramp: +-0.2 m/s and +-30 deg/s a sample
                target = cmd + ramp * t0 * np.where(k % 10 < 5, 1.0, -1.0)
            else:
                target = np.column_stack([0.3 + 0.15 * np.sin(0.2 * k + np.arange(n)),
                                          0.4 * np.sin(0.13 * k + np.arange(n))])
                target += rng.normal(0.0, [0.01, 0.03], (n, 2))
            cmd = np.clip(target, cmd - ramp * t0, cmd + ramp * t0)
            fleet.command(cmd[:, 0], cmd[:, 1])
            aware.sent(cmd[:, 0], cmd[:, 1])
            blind.sent(cmd[:, 0], cmd[:, 1])
        fleet.stop()
    finally:
        fleet.close()
    return seen_aware, seen_blind


def test_a_link_without_latency_reads_zero_once_the_ramp_is_modelled() -> None:
    aware, blind = _drive(0.0)
    after_start = np.array(aware[5:])
    assert (after_start == 0).all(), np.unique(after_start, return_counts=True)
    # The same commands fool an estimator that does not know the ramp: the test exercises it.
    assert (np.array(blind[5:]) >= 1).any()


@pytest.mark.parametrize(("one_way_s", "half_samples"), [(0.05, 2), (0.1, 4)])
def test_a_link_with_latency_reads_it_in_half_samples(one_way_s: float, half_samples: int) -> None:
    aware, _ = _drive(one_way_s)
    settled = np.array(aware[40:])
    assert (settled == half_samples).mean() > 0.95, np.unique(settled, return_counts=True)


@given(st.lists(st.tuples(st.floats(-1.5, 1.5), st.floats(-3.0, 3.0)), min_size=8, max_size=8),
       st.sampled_from([None, (0.3, 1.0), (0.0, 2.5), (5.0, 0.01)]),
       st.integers(-6, -1), st.integers(0, 4))
@settings(max_examples=60, deadline=None)
def test_the_float_ramp_model_is_the_array_one(commands: list[tuple[float, float]],
                                               ramp: tuple[float, float] | None,
                                               late: int, h: int) -> None:
    """The estimator runs the ramp model in Python floats (scalar work); the array version,
    `_acting`, is its definition: the same figures, bit for bit."""
    n = 2
    est = LatencyEstimator(np.tile([0.24, 0.23, 0.004, 0.98, 0.003, 1.0], (n, 1)),
                           np.full(n, 0.2), 0.1, ramp=None if ramp is None else np.array(ramp))
    for k in range(0, len(commands), n):
        pair = np.array(commands[k:k + n])
        est.sent(pair[:, 0], pair[:, 1])
    # late: half samples from the command's arrival (what observe and predict ask, <= -1)
    assert np.array_equal(np.array(est._acting_floats(late)), est._acting(late + h, h))
