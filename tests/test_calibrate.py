"""``p3dx calibrate`` and `p3dx.calibration`: the excitation stays in its area, the shaped
setpoints are the firmware's, theta is recovered on the emulator, logs and YAML round-trip."""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from p3dx import calibration as C
from p3dx import protocol as P
from p3dx.calibration.session import drive, emulated_robot, prepare, run_excitation
from p3dx.control.model import THETA_PAPER, steady_state
from p3dx.emulator import Faults, RobotSpec, Server, World
from p3dx.log import LogWriter, read
from p3dx.params import builtin_params, load_params
from p3dx.tools import cli

PARAMS = builtin_params("p3dx-sh")
DEG = math.pi / 180
#: the firmware's ramps once calibrate has set them to the top values
TOP = C.RampLimits.from_params(PARAMS).with_top_accelerations()
#: three robots whose theta is off the paper's by up to 20 %, each parameter its own way
SCALES = np.round(np.random.default_rng(6).uniform(0.8, 1.2, (3, 6)), 3).tolist()
#: SIP velocity noise of each wheel, and what it makes of u and w
NOISE = 0.005
NOISE_U = NOISE / math.sqrt(2)
NOISE_W = NOISE * math.sqrt(2) / (2 * PARAMS.half_axle_m)


def assert_meets_targets(theta: np.ndarray, truth: np.ndarray) -> None:
    """The issue's targets: theta1, 2, 4, 6 within 3 %; theta3, 5 within 0.002."""
    for i in (0, 1, 3, 5):
        assert abs(theta[i] - truth[i]) <= 0.03 * truth[i], f"theta{i + 1}"
    for i in (2, 4):
        assert abs(theta[i] - truth[i]) <= 0.002, f"theta{i + 1}"


# ---------------------------------------------------------------------------------------------
# The whole tool on the emulator, lock-step


@pytest.mark.parametrize("case", range(len(SCALES)))
def test_emulated_calibration_recovers_theta(case: int, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    scale = SCALES[case]
    out = tmp_path / "robot.yaml"
    log = tmp_path / "run.mcap"
    argv = ["calibrate", "--emulated", "--theta-scale", ",".join(map(str, scale)),
            "--noise", str(NOISE), "--seed", str(case), "--out", str(out), "--json", "--quiet"]
    if case == 0:
        argv += ["--log", str(log)]
    assert cli.main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    truth = THETA_PAPER * np.array(scale)
    np.testing.assert_allclose(res["true_theta"], truth)
    theta = np.array(res["theta"])
    assert_meets_targets(theta, truth)
    # The standard errors mean what they say (five of them cover the error).
    assert np.all(np.abs(theta - truth) <= 5 * np.array(res["theta_std"]))
    val = res["validation"]
    assert val["holdout"] == "the run's validation segments"
    assert val["r2_u"] >= 0.98 and val["r2_w"] >= 0.98
    assert val["samples"] >= 80
    assert 60.0 <= res["excitation_s"] <= 125.0
    assert res["latency_ms"] == 0.0 and not res["latency_estimated"]  # lock-step: known
    # With the firmware's ramps modelled the residual is the measurement noise; taking the
    # commands as steps leaves several times more.
    assert res["fit"]["rms_u_mps"] == pytest.approx(NOISE_U, rel=0.15)
    assert res["fit"]["rms_w_radps"] == pytest.approx(NOISE_W, rel=0.15)
    assert res["naive_fit"]["rms_u_mps"] > 3 * res["fit"]["rms_u_mps"]
    assert res["naive_fit"]["rms_w_radps"] > 3 * res["fit"]["rms_w_radps"]

    # The params file loads back: theta and theta_std, everything else the robot's.
    loaded = load_params(out)
    np.testing.assert_allclose(loaded.theta, theta, rtol=1e-12)
    np.testing.assert_allclose(loaded.theta_std, res["theta_std"], rtol=1e-12)
    assert loaded.replace(theta=PARAMS.theta, theta_std=None) == PARAMS
    text = out.read_text()
    assert "held out" in text and "R^2" in text
    assert "working accelerations (2 m/s^2, 300 deg/s^2" in text  # set to the top values

    if case == 0:
        check_logged_run(log)


def check_logged_run(log: Path) -> None:
    """The run stayed inside 2x2 m (body included), ended at rest near its start with the
    motors off, and the log says which samples were held out."""
    area = C.parse_space("2x2", PARAMS)
    states = [r.data for r in read(log) if r.topic == "/robot/state"]
    x = np.array([s["x"] for s in states])
    y = np.array([s["y"] for s in states])
    ax, ay = area.abort_half
    assert np.max(np.abs(x)) <= ax and np.max(np.abs(y)) <= ay
    moving = [s for s in states if s["motors_enabled"]]
    last = moving[-1]
    assert math.hypot(last["x"], last["y"]) < 0.06
    assert abs(last["yaw"]) < 4 * DEG
    assert not states[-1]["motors_enabled"]
    rec = C.recording_from_log(log)
    kinds = [m.kind for m in rec.markers]
    assert kinds[-1] == "end" and "validate" in kinds and kinds.count("identify") >= 5


def test_emulated_run_fits_a_small_space(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "small.mcap"
    argv = ["calibrate", "--emulated", "--quick", "--space", "1.5x1.3",
            "--theta-scale", "0.8,0.8,1,0.8,1,0.8", "--log", str(log),
            "--out", str(tmp_path / "r.yaml"), "--json", "--quiet"]
    # The short excitation has no held circles: theta3 and theta5 are not pinned down, so
    # calibrate refuses to write them, and writes them marked only when forced.
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "theta5 is not excited" in err and "--force" in err
    # the run's log is kept, and the hint forces from it, without driving the robot again
    assert f"p3dx calibrate --log {log} --out {tmp_path / 'r.yaml'} --force" in err
    assert not (tmp_path / "r.yaml").exists()
    assert cli.main(argv + ["--force"]) == 2  # the same command again: its log exists
    assert "the file exists" in capsys.readouterr().err
    assert cli.main(argv + ["--force", "--overwrite"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["forced"] and any("theta5" in p for p in res["problems"])
    assert (tmp_path / "r.yaml").read_text().startswith("# NOT VALIDATED: written with --force")
    area = C.parse_space("1.5x1.3", PARAMS)
    states = [r.data for r in read(log) if r.topic == "/robot/state"]
    assert max(abs(s["x"]) for s in states) <= area.abort_half[0]
    assert max(abs(s["y"]) for s in states) <= area.abort_half[1]
    truth = THETA_PAPER * np.array([0.8, 0.8, 1, 0.8, 1, 0.8])
    for i in (0, 1, 3, 5):  # the short excitation still gets the main parameters
        assert res["theta"][i] == pytest.approx(truth[i], rel=0.03)


# ---------------------------------------------------------------------------------------------
# Real time: a robot on a URL, and its log


def test_calibrate_a_robot_over_tcp_then_its_log(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    scale = (1.1, 0.9, 1.15, 0.85, 1.0, 1.1)
    world = World([RobotSpec(name="robot1", faults=Faults(theta_scale=scale,
                                                          velocity_noise_mps=NOISE))])
    log, out = tmp_path / "rt.mcap", tmp_path / "rt.yaml"
    with Server(world, tcp_base=0) as srv:
        thread = threading.Thread(target=srv.serve_forever, daemon=True)
        thread.start()
        try:
            rc = cli.main(["calibrate", f"socket://127.0.0.1:{srv.endpoints[0].tcp[1]}",
                           "--quick", "--log", str(log), "--out", str(out), "--json",
                           "--quiet", "--force"])
        finally:
            srv.stop()
            thread.join(5.0)
    assert rc == 0
    first = json.loads(capsys.readouterr().out)
    fw = world.firmwares[0]
    assert not fw.motors_enabled and fw.state == "wait"  # stopped, ENABLE 0, CLOSE
    truth = THETA_PAPER * np.array(scale)
    for i in (0, 1, 3, 5):
        assert first["theta"][i] == pytest.approx(truth[i], rel=0.03)
    assert first["validation"]["r2_u"] >= 0.98 and first["validation"]["r2_w"] >= 0.98
    # Estimated from the log's timestamps: a local TCP link adds well under a cycle.
    assert first["latency_estimated"] and 0.0 <= first["latency_ms"] < 10.0
    assert first["fit"]["rms_u_mps"] == pytest.approx(NOISE_U, rel=0.2)

    rec = C.recording_from_log(log)
    assert rec.robot == "robot" and rec.config is not None and rec.subtype == "p3dx-sh"
    assert any(isinstance(c, P.SetA) and c.value == 2000 for _, c in rec.commands)
    assert [m.kind for m in rec.markers][-1] == "end"

    # The log alone gives the same fit.
    assert cli.main(["calibrate", "--log", str(log), "--out", str(tmp_path / "again.yaml"),
                     "--json", "--force"]) == 0
    second = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(second["theta"], first["theta"], rtol=1e-9)
    assert second["validation"]["r2_u"] == pytest.approx(first["validation"]["r2_u"])


def test_latency_is_found_from_the_residual() -> None:
    builder = C.RecordingBuilder("robot")
    link = emulated_robot(Faults(velocity_noise_mps=NOISE, latency_s=0.02), 4, builder)
    run_excitation(link, "2x2", quick=True, on_marker=builder.marker)
    link.close()
    cal = C.calibrate(builder.build(), PARAMS)
    # 20 ms each way: the command acts 40 ms after the SIP it answers was measured.
    assert cal.latency_estimated
    assert cal.latency_s == pytest.approx(0.040, abs=0.003)
    for i in (0, 1, 3, 5):
        assert cal.theta[i] == pytest.approx(THETA_PAPER[i], rel=0.03)


# ---------------------------------------------------------------------------------------------
# The shaped setpoint


def test_shaped_setpoints_are_the_firmwares() -> None:
    """Rebuilt from the bytes the driver sent, the setpoints equal the emulated firmware's at
    every SIP: ramps at limits changed mid-run, sign changes, STOP, motors off and on."""
    builder = C.RecordingBuilder("robot")
    link = emulated_robot(Faults(), 0, builder)
    link.enable_motors()
    fw = link.lockstep.world.firmwares[0]
    rng = np.random.default_rng(3)
    seen = []
    v = w = 0.0
    for k in range(160):
        link.wait_state()
        seen.append((link.clock(), *fw.setpoints))
        if k % 40 == 5:
            link.set_limits(trans_accel=rng.uniform(0.2, 2.0), trans_decel=rng.uniform(0.2, 2.0),
                            rot_accel=rng.uniform(0.5, 5.0), rot_decel=rng.uniform(0.5, 5.0))
        if k % 6 == 0:
            v, w = rng.uniform(-0.9, 0.9), rng.uniform(-3.0, 3.0)
        if k == 100:
            link.stop()
        elif k == 120:
            link.disable_motors()
        elif k == 124:
            link.enable_motors()
        elif not 100 <= k < 124:
            link.set_velocity(v, w)
    rec = builder.build()
    assert rec.config is not None
    t, u, wr = np.array(seen).T
    shaped = C.shaped_setpoints(rec.commands, C.RampLimits.from_config(rec.config, PARAMS),
                                t_end=float(t[-1]))
    assert np.ptp(u) > 1.0 and np.ptp(wr) > 3.0
    np.testing.assert_allclose(shaped.u_at(t), u, atol=1e-9)
    np.testing.assert_allclose(shaped.w_at(t), wr, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.floats(0.01, 1.5), st.integers(-1200, 1200)), min_size=1,
             max_size=10),
    st.floats(0.1, 3.0), st.floats(0.1, 3.0),
)
def test_ramps_move_at_their_limits(steps: list[tuple[float, int]], accel: float,
                                    decel: float) -> None:
    limits = C.RampLimits(accel, decel, 1.0, 1.0, 3.0, 3.0, 1.2, 5.0, 1.2, 5.0,
                          watchdog_s=1e9)
    cmds: list[tuple[float, P.Command]] = [(0.0, P.Enable(1))]
    t = 0.0
    for gap, mm in steps:
        cmds.append((t, P.Vel(mm)))
        t += gap
    target = max(-1.2, min(1.2, steps[-1][1] / 1000.0))
    shaped = C.shaped_setpoints(cmds, limits, t_end=t + 2.4 / min(accel, decel) + 1.0)
    tt, vv = shaped.tu, shaped.vu
    dv, dtt = np.diff(vv), np.diff(tt)
    slope = np.abs(dv[dtt > 1e-6] / dtt[dtt > 1e-6])
    grows = (np.abs(vv[1:]) > np.abs(vv[:-1]) + 1e-12)[dtt > 1e-6]
    assert np.all(slope[grows] <= accel * (1 + 1e-9))
    assert np.all(slope[~grows] <= decel * (1 + 1e-9))
    assert vv[-1] == pytest.approx(target, abs=1e-9)
    assert np.all(np.abs(vv) <= 1.2 + 1e-12)


@settings(max_examples=40, deadline=None)
@given(st.floats(1.0, 12.0), st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
       st.floats(0.005, 0.095), st.floats(-1.0, 1.0))
@example(rate=4.0, values=[0.0, 0.0, 1.0], corner=0.09375, y0=0.0)  # a corner between points
def test_effective_input_is_the_exact_hold_equivalent(rate: float, values: list[float],
                                                      corner: float, y0: float) -> None:
    """A first-order row driven by a setpoint with a corner inside the interval ends where
    the same row held at the effective input ends."""
    dt = 0.1
    bt = np.array([0.0, corner, dt])
    bv = np.array(values)
    eff = float(C.effective_inputs(bt, bv, np.array([0.0]), dt, rate, points=200)[0])
    # RK4 on y' = rate*(v(t) - y), fine steps
    n = 500
    h = dt / n
    y = y0
    for i in range(n):
        t = i * h
        k1 = rate * (np.interp(t, bt, bv) - y)
        k2 = rate * (np.interp(t + h / 2, bt, bv) - (y + h / 2 * k1))
        k3 = rate * (np.interp(t + h / 2, bt, bv) - (y + h / 2 * k2))
        k4 = rate * (np.interp(t + h, bt, bv) - (y + h * k3))
        y += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    p = math.exp(-rate * dt)
    # The midpoint rule (200 points) is exact for smooth setpoints and misses by O(h^2) at a
    # ramp corner between two of its points: up to about 2e-5 of a unit step (seen at
    # corner = 0.09375, rate 4); 1e-4 still fails any real error of the weighting.
    assert p * y0 + (1 - p) * eff == pytest.approx(y, abs=1e-4)


# ---------------------------------------------------------------------------------------------
# Plan and safety


@pytest.mark.parametrize("space", ["2x2", "1.4x1.4", "3x1.6"])
def test_plan_keeps_the_robot_inside(space: str) -> None:
    area = C.parse_space(space, PARAMS)
    plan = C.plan_excitation(area, theta=PARAMS.theta, half_axle=PARAMS.half_axle_m,
                             limits=TOP)
    assert {s.kind for s in plan.segments} == {"identify", "validate"}
    hx, hy = area.plan_half
    lively = THETA_PAPER * np.array([0.8, 0.8, 1.0, 0.8, 1.0, 0.8])
    for seg in plan.segments:
        for th in (THETA_PAPER, lively):
            path = C.predict_path(seg, th, PARAMS.a_m, plan.dt, TOP)
            assert np.max(np.abs(path[:, 0])) <= hx + 1e-9, seg.name
            assert np.max(np.abs(path[:, 1])) <= hy + 1e-9, seg.name
        assert np.max(np.abs(seg.uc)) <= 0.8 * 1.2 + 1e-9
        assert np.max(np.abs(seg.wc)) <= 0.8 * 300 * DEG + 1e-9


def test_circles_hold_the_inner_wheel_still() -> None:
    """Designed for the robot's actual speeds: outer wheel at 95 % of the limit, inner at
    rest, the circle centred on the start."""
    th = THETA_PAPER * np.array([1.2, 0.9, 1.1, 1.2, 0.8, 0.85])
    seg = C.circle_segment(C.CircleDesign(False, True, 2), th, v_max=1.2, w_max=300 * DEG,
                           half_axle=PARAMS.half_axle_m, dt=0.1)
    u, w = (float(v) for v in steady_state((seg.uc[0], seg.wc[0]), th))
    h = PARAMS.half_axle_m
    assert u < 0 < w
    assert abs(u) + h * abs(w) == pytest.approx(0.95 * 1.2, rel=1e-6)
    assert abs(u) - h * abs(w) == pytest.approx(0.0, abs=1e-6)
    # the circle's centre, start + radius to the left of the heading, is the origin
    assert seg.start[1] + u / w == pytest.approx(0.0, abs=1e-12)


def test_space_must_be_given_and_large_enough() -> None:
    with pytest.raises(C.CalibrationError, match="expected WxH"):
        C.parse_space("2 by 2", PARAMS)
    with pytest.raises(C.CalibrationError, match="too small"):
        C.parse_space("1x1", PARAMS)


def test_runner_stops_a_robot_that_leaves_the_area() -> None:
    plan = C.plan_excitation(C.parse_space("2x2", PARAMS), limits=TOP)
    runner = C.ExcitationRunner(plan, v_max=1.2, w_max=5.0)
    assert runner.step(1, 0.0, 0.0, 0.0, 0.0, 0.0) is not None
    with pytest.raises(C.SafetyError, match="left the safe area"):
        runner.step(2, 0.0, -0.7, 0.0, 0.0, 0.0)


def test_runner_gives_up_a_return_that_gets_nowhere() -> None:
    plan = C.plan_excitation(C.parse_space("2x2", PARAMS), limits=TOP)
    runner = C.ExcitationRunner(plan, v_max=1.2, w_max=5.0, return_timeout_s=2.0)
    with pytest.raises(C.SafetyError, match="did not get back"):
        for seq in range(1, 100):  # a robot that does not move
            runner.step(seq, 0.3, 0.2, 0.0, 0.0, 0.0)


def test_runner_plays_segments_between_returns() -> None:
    """On a perfect robot the runner's commands are the plan's, in order, with returns."""
    plan = C.plan_excitation(C.parse_space("2x2", PARAMS), limits=TOP, quick=True)
    runner = C.ExcitationRunner(plan, v_max=1.2, w_max=5.0)
    seg = plan.segments[0]
    # At rest at the start: the first return ends after a few cycles at rest.
    seq = 0
    while runner.phase is None or runner.phase.segment is None:
        seq += 1
        cmd = runner.step(seq, 0.0, 0.0, 0.0, 0.0, 0.0)
        assert cmd is not None
    got = [cmd]
    for k in range(1, seg.cycles):
        got.append(runner.step(seq + k, 0.0, 0.0, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(np.array(got), np.column_stack([seg.uc, seg.wc]))
    assert runner.markers[0].kind == "recentre" and runner.markers[1].name == seg.name


class _InterruptedRunner:
    def __init__(self) -> None:
        self.calls = 0

    def step(self, *args: float) -> tuple[float, float]:
        self.calls += 1
        if self.calls > 10:
            raise KeyboardInterrupt
        return 0.4, 1.0


def test_an_interrupt_stops_the_robot() -> None:
    link = emulated_robot(Faults(), 0, C.RecordingBuilder("robot"))
    prepare(link)
    fw = link.lockstep.world.firmwares[0]
    assert fw.motors_enabled and fw.accelerations == pytest.approx(
        (PARAMS.trans_accel_top_mps2,) * 2 + (PARAMS.rot_accel_top_radps2,) * 2, rel=1e-3)
    with pytest.raises(KeyboardInterrupt):
        drive(link, _InterruptedRunner())
    assert fw.targets == (0.0, 0.0)


# ---------------------------------------------------------------------------------------------
# Logs and errors


def test_a_log_without_raw_bytes_uses_the_command_topic(tmp_path: Path) -> None:
    """`Robot` also logs each decoded command; a log cut down to those fits the same."""
    builder = C.RecordingBuilder("robot")
    link = emulated_robot(Faults(velocity_noise_mps=NOISE), 2, builder)
    run_excitation(link, "2x2", quick=True, on_marker=builder.marker)
    full = builder.build()
    path = tmp_path / "commands-only.mcap"
    with LogWriter(path) as w:
        for t, cmd in full.commands:
            w.message("/robot/command", t, {"name": P.packet_name(cmd),
                                             "fields": P.packet_fields(cmd)}, "p3dx.Command")
        for i in range(full.samples):
            w.message("/robot/state", float(full.t[i]), {
                "seq": int(full.seq[i]), "x": full.x[i], "y": full.y[i], "yaw": full.yaw[i],
                "v": full.v[i], "w": full.w[i], "motors_enabled": bool(full.enabled[i])},
                "p3dx.RobotState")
        for m in full.markers:
            w.message(C.MARKER_TOPIC, 0.0, {"seq": m.seq, "name": m.name, "kind": m.kind},
                      "p3dx.CalibrationSegment")
    rec = C.recording_from_log(path)
    motion = (P.Vel, P.RVel, P.SetA, P.SetRA, P.Enable)
    assert [c for _, c in rec.commands if isinstance(c, motion)] == \
        [c for _, c in full.commands if isinstance(c, motion)]
    a = C.calibrate(rec, PARAMS, latency_s=0.0)
    b = C.calibrate(full, PARAMS, latency_s=0.0)
    np.testing.assert_allclose(a.theta, b.theta, rtol=1e-9)

    # A position-loop command in the data is refused, not silently mis-modelled.
    mid = float(full.t[full.samples // 2])
    full.commands = sorted(full.commands + [(mid, P.Move(200))], key=lambda c: c[0])
    with pytest.raises(C.CalibrationError, match="VEL2/MOVE/HEAD"):
        C.calibrate(full, PARAMS, latency_s=0.0)


def test_a_lockstep_run_log_fits_per_robot(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """`p3dx run --log` (lock-step) records raw bytes only: the states come from the SIPs in
    them, and each robot of the formation is fitted on its own with --name."""
    log = tmp_path / "run.mcap"
    assert cli.main(["run", "sim-circle", "--duration", "30", "--log", str(log)]) == 0
    capsys.readouterr()
    assert cli.main(["calibrate", "--log", str(log)]) == 2
    assert "several robots (r1, r2, r3); choose one with --name" in capsys.readouterr().err
    rec = C.recording_from_log(log, "r2")
    cycles = [r.data for r in read(log) if r.topic == "/mission/formation"]
    # The SIP-derived states are the driver's: the run's controller measured the same
    # velocities (its `measured` rows: x, y, psi, u, w) at every cycle.
    assert rec.samples >= len(cycles)
    u_run = np.array([c["measured"][1][3] for c in cycles])
    w_run = np.array([c["measured"][1][4] for c in cycles])
    assert max(abs(u_run)) > 0.1 and max(abs(w_run)) > 0.1
    assert any(np.allclose(u_run, rec.v[k:k + len(cycles)], atol=1e-9)
               and np.allclose(w_run, rec.w[k:k + len(cycles)], atol=1e-9) for k in range(3))
    out = tmp_path / "r2.yaml"
    rc = cli.main(["calibrate", "--log", str(log), "--name", "r2", "--out", str(out), "--json",
                   "--force"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["robot"] == "r2"
    for i in (0, 1, 3, 5):  # the formation's start transient excites the main parameters
        assert res["theta"][i] == pytest.approx(THETA_PAPER[i], rel=0.03)
    assert load_params(out).theta == pytest.approx(res["theta"])


def test_a_fit_the_data_cannot_support_is_refused() -> None:
    """The issue's real-time run: the held-out block did not vary (R² nan) and theta5 came out
    -0.000229 ± 0.0097 against a nominal -0.0037. Both are named; a good fit passes."""
    t = np.arange(20) * 0.1
    flat = C.Validation(t, np.zeros(20), np.zeros(20), np.zeros(20), np.zeros(20))  # stopped
    theta = list(THETA_PAPER)
    theta[4] = -0.000229
    stderr = [1e-4, 1e-4, 1e-5, 1e-4, 0.0097, 1e-4]
    problems = C.trust_problems(theta, stderr, THETA_PAPER, flat)
    assert len(problems) == 3
    assert problems[0].startswith("theta5 is not excited by the data: -0.000229 ± 0.0097")
    assert "R² of u is undefined" in problems[1] and "R² of omega is undefined" in problems[2]
    moving = np.sin(t)
    good = C.Validation(t, moving, moving, moving + 1e-3, moving - 1e-3)
    stderr[4] = 0.0005
    assert C.trust_problems(THETA_PAPER, stderr, THETA_PAPER, good) == []
    stderr[0] = float("nan")
    assert C.trust_problems(THETA_PAPER, stderr, THETA_PAPER, good)[0].startswith("theta1")
    poor = C.Validation(t, moving, moving, moving, 0.2 * moving)
    stderr[0] = 1e-4
    problems = C.trust_problems(THETA_PAPER, stderr, THETA_PAPER, poor)
    assert problems == ["held-out R² of omega is -2.505 (< 0.9): the fitted model does not "
                        "predict the robot"]


def test_bad_logs_and_arguments_are_one_line_errors(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "missing.mcap"
    assert cli.main(["calibrate", "--log", str(missing)]) == 2
    assert "no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    assert cli.main(["calibrate", "--log", str(junk)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    empty = tmp_path / "empty.mcap"
    with LogWriter(empty) as w:
        w.pose("robot", 1.0, 0.0, 0.0, 0.0)
    assert cli.main(["calibrate", "--log", str(empty)]) == 2
    assert "no robot in the log" in capsys.readouterr().err
    two = tmp_path / "two.mcap"
    with LogWriter(two) as w:
        for name in ("a", "b"):
            w.message(f"/{name}/state", 1.0, {"seq": 1, "x": 0, "y": 0, "yaw": 0, "v": 0,
                                              "w": 0}, "p3dx.RobotState")
    assert cli.main(["calibrate", "--log", str(two)]) == 2
    assert "several robots (a, b)" in capsys.readouterr().err
    assert cli.main(["calibrate"]) == 2
    assert "give a robot URL" in capsys.readouterr().err
    assert cli.main(["calibrate", "socket://127.0.0.1:1", "--emulated"]) == 2
    assert "not both" in capsys.readouterr().err
    assert cli.main(["calibrate", "--emulated", "--theta-scale", "1,2"]) == 2
    assert "--theta-scale" in capsys.readouterr().err
    assert cli.main(["calibrate", "--emulated", "--space", "0.9x3"]) == 2
    assert "too small" in capsys.readouterr().err


def test_a_late_sip_is_not_a_jump_but_a_shifted_clock_is(tmp_path: Path) -> None:
    """A daemon's log: one SIP 71 ms late at the mission's start, the next 39 ms (the daemon
    busy installing the mission), then on time again. That is a delay, not the SIP clock
    jumping; a shift that stays (a reconnection, a restarted robot) is refused."""
    import dataclasses

    log = tmp_path / "run.mcap"
    assert cli.main(["run", "sim-circle", "--duration", "30", "--log", str(log)]) == 0
    rec = C.recording_from_log(log, "r2")
    mid = rec.samples // 2
    late = rec.t.copy()
    late[mid] += 0.071
    late[mid + 1] += 0.039
    delayed = C.calibrate(dataclasses.replace(rec, t=late), PARAMS, latency_s=0.0)
    on_time = C.calibrate(rec, PARAMS, latency_s=0.0)
    assert delayed.theta == pytest.approx(on_time.theta, rel=0.02)
    shifted = rec.t.copy()
    shifted[mid:] += 0.3
    with pytest.raises(C.CalibrationError, match=r"SIP timing jumps by (2[5-9]|3[0-2])\d ms"):
        C.calibrate(dataclasses.replace(rec, t=shifted), PARAMS, latency_s=0.0)
