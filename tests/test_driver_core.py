"""DriverCore in lock-step with the firmware core (virtual time, in memory), and by hand.

A `Bench` carries bytes between one `DriverCore` and one `Firmware` at once, in virtual time,
with optional faults on the way (filters, junk, corruption) and a serial baud model: bytes sent
at a baud the other side is not listening at arrive as garbage.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx import protocol as P
from p3dx.driver import (
    CommandTimeout,
    Connected,
    ConnectFailed,
    DriverCore,
    Event,
    Limits,
    Lost,
    Reconnected,
    RobotState,
    SetBaud,
    State,
)
from p3dx.emulator import Faults, RobotSpec, World
from p3dx.emulator.firmware import Firmware
from p3dx.params import builtin_params

SH = builtin_params("p3dx-sh")
DX = builtin_params("p3dx")

Filter = Callable[[bytes], bytes]


def _frames(data: bytes) -> list[bytes]:
    """Whole frames of a robot→client chunk (the firmware only writes whole frames)."""
    out, pos = [], 0
    while pos + 3 <= len(data):
        n = data[pos + 2]
        out.append(data[pos : pos + 3 + n])
        pos += 3 + n
    return out


def drop_ids(*ids: int) -> Filter:
    def f(data: bytes) -> bytes:
        return b"".join(fr for fr in _frames(data) if fr[3] not in ids)

    return f


def drop_commands(*numbers: int) -> Filter:
    dec = P.Decoder("client")

    def f(data: bytes) -> bytes:
        kept = [c for c in dec.feed(data) if getattr(c, "number", c) not in numbers]
        return b"".join(c.encode() for c in kept)

    return f


class Bench:
    """One core and one firmware (or none: a silent robot), bytes carried at once."""

    def __init__(
        self,
        core: DriverCore,
        fw: Firmware | None,
        *,
        to_fw: Filter | None = None,
        to_core: Filter | None = None,
        controller: Callable[[Bench, RobotState], None] | None = None,
    ) -> None:
        self.core, self.fw = core, fw
        self.to_fw, self.to_core = to_fw, to_core
        self.controller = controller
        self.t = 0.0
        self.events: list[Event] = []
        self.tx: list[tuple[float, int, P.Command]] = []  # (time, baud, command) as sent
        self.states: list[tuple[RobotState, tuple[float, float, float]]] = []  # with truth
        self._tx_decoder = P.Decoder("client")
        self.started = False

    def _to_fw(self, data: bytes, t: float) -> bytes:
        for cmd in self._tx_decoder.feed(data):
            self.tx.append((t, self.core.baud, cmd))
        if self.fw is None:
            return b""
        if self.core.serial and self.core.baud != self.fw.host_baud:
            data = bytes(len(data))  # wrong baud: framing garbage
        if self.to_fw:
            data = self.to_fw(data)
        return self.fw.feed(data, t) if data else b""

    def _to_core(self, data: bytes) -> bytes:
        if self.fw is not None and self.core.serial and self.core.baud != self.fw.host_baud:
            data = bytes(len(data))
        if self.to_core and data:
            data = self.to_core(data)
        return data

    def _settle(self, t: float) -> None:
        core, fw = self.core, self.fw
        for _ in range(200):
            out = core.poll(t)
            reply = self._to_fw(out, t) if out else b""
            if fw is not None:
                reply += fw.advance(t)
            reply = self._to_core(reply) if reply else b""
            events = core.feed(reply, t)
            self.events += events
            for ev in events:
                if isinstance(ev, State):
                    truth = fw.true_pose(t) if fw is not None else (0.0, 0.0, 0.0)
                    self.states.append((ev.state, truth))
                    if self.controller is not None:
                        self.controller(self, ev.state)
            if not out and not reply and not events and core.next_deadline() > t:
                return
        raise AssertionError("lock-step did not settle")

    def run(self, duration: float, until: Callable[[], bool] | None = None) -> None:
        if not self.started:
            self.core.start(self.t)
            self.started = True
        end = self.t + duration
        while True:
            self._settle(self.t)
            if until is not None and until():
                return
            nxt = min(self.core.next_deadline(), end)
            if self.fw is not None:
                nxt = min(nxt, self.fw.next_deadline())
            if self.t >= end:
                return
            self.t = max(nxt, self.t + 1e-6)

    def connect(self, timeout: float = 20.0) -> Connected:
        self.run(timeout, until=lambda: self.core.connected or self.core.closed)
        found = [e for e in self.events if isinstance(e, Connected | ConnectFailed)]
        assert found and isinstance(found[-1], Connected), f"not connected: {found}"
        return found[-1]

    def sent(self, kind: type | tuple[type, ...]) -> list[tuple[float, int, P.Command]]:
        return [x for x in self.tx if isinstance(x[2], kind)]

    def of(self, kind: type) -> list[Event]:
        return [e for e in self.events if isinstance(e, kind)]


def sh_firmware(**kw: object) -> Firmware:
    return Firmware(SH, **kw)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# Handshake


def test_tcp_connect_follows_aria_order() -> None:
    bench = Bench(DriverCore(link="tcp"), sh_firmware(name="Emu1"))
    ev = bench.connect()
    assert ev.identity.name == "Emu1"
    assert ev.identity.robot_type == "Pioneer" and ev.identity.subtype == "p3dx-sh"
    assert ev.config is not None and ev.config.name == "Emu1"
    assert ev.params.subtype == "p3dx-sh"
    assert ev.limits.source == "config"
    assert ev.limits.trans_vel_max_mps == pytest.approx(SH.trans_vel_max_mps)
    sent = [c for _, _, c in bench.tx]
    # SYNC0, SYNC1, SYNC2 (= bare PULSE, OPEN, CLOSE), then OPEN 1 and CONFIG 1
    assert sent[:5] == [P.Pulse(), P.Open(), P.Close(), P.Open(1), P.ConfigRequest(1)]
    # ARIA waits one cycle between the SYNC2 reply and OPEN
    t_sync2 = bench.tx[2][0]
    assert bench.tx[3][0] - t_sync2 == pytest.approx(0.1)
    assert bench.fw is not None and bench.fw.state == "open"
    assert ev.baud == 9600 and not bench.of(SetBaud)


def test_serial_connect_switches_to_38400() -> None:
    fw = sh_firmware(link="serial")
    bench = Bench(DriverCore(link="serial"), fw)
    ev = bench.connect()
    assert ev.baud == 38400 and bench.core.baud == 38400 and fw.host_baud == 38400
    assert [c for _, _, c in bench.sent(P.HostBaud)] == [P.HostBaud(2)]
    # the modem string went first (the firmware skipped it)
    assert fw.decoder_stats.skipped_bytes >= len(b"WMS2\r")
    assert [e.baud for e in bench.of(SetBaud)] == [38400]
    bench.run(1.0)
    assert len(bench.states) >= 9  # SIPs flow at the new baud


def test_baud_switch_falls_back_when_no_packet_arrives() -> None:
    # A robot that ignores HOSTBAUD: ARIA waits 900 ms at the new rate, then goes back.
    fw = sh_firmware(link="serial")
    bench = Bench(DriverCore(link="serial"), fw, to_fw=drop_commands(P.HostBaud.number))
    ev = bench.connect()
    assert fw.host_baud == 9600 and bench.core.baud == 9600
    assert [e.baud for e in bench.of(SetBaud)] == [38400, 9600]
    assert bench.core.stats.baud_switch_failures == 1
    assert ev.baud == 9600
    bench.run(1.0)
    assert bench.states and bench.states[-1][0].t > bench.t - 0.2


def test_no_config_reply_uses_params_limits_and_takes_a_second_longer() -> None:
    quick = Bench(DriverCore(link="tcp"), sh_firmware())
    quick.connect()
    bench = Bench(DriverCore(link="tcp"), sh_firmware(), to_core=drop_ids(0x20))
    ev = bench.connect()
    assert ev.config is None
    assert ev.limits == Limits.from_params(SH)
    assert ev.limits.source == "params"
    assert bench.t - quick.t == pytest.approx(1.0, abs=0.15)
    # ARIA re-sends CONFIG 1 after connecting when none came; CONFIG was re-sent every 200 ms
    configs = [t for t, _, c in bench.sent(P.ConfigRequest)]
    assert len(configs) >= 6
    assert all(b - a >= 0.2 - 1e-9 for a, b in zip(configs, configs[1:], strict=False))


def test_a_lost_open_is_sent_again() -> None:
    dec = P.Decoder("client")
    dropped = []

    def drop_first_open(data: bytes) -> bytes:
        out = b""
        for c in dec.feed(data):
            if c == P.Open(1) and not dropped:
                dropped.append(c)
                continue
            out += c.encode()
        return out

    fw = sh_firmware()
    bench = Bench(DriverCore(link="tcp"), fw, to_fw=drop_first_open)
    ev = bench.connect()
    assert dropped and ev.config is not None
    assert [c for _, _, c in bench.tx].count(P.Open(1)) == 2
    bench.run(0.5)
    assert len(bench.states) >= 4 and not bench.of(Lost)


def test_robot_already_open_and_streaming_is_closed_then_synced() -> None:
    fw = sh_firmware()
    # A previous client opened the robot, enabled the motors and left it driving.
    boot = (P.Sync(0).encode() + P.Sync(1).encode() + P.Sync(2).encode() + P.Open(1).encode()
            + P.Enable(1).encode() + P.Vel(200).encode())
    fw.feed(boot, 0.0)
    assert fw.state == "open"
    bench = Bench(DriverCore(link="tcp"), fw)
    bench.t = 0.35
    fw.advance(0.3)  # SIPs the old client read
    ev = bench.connect()
    assert bench.core.stats.already_open >= 1
    assert fw.stats.closes >= 1
    assert P.Close(1) in [c for _, _, c in bench.tx]
    assert ev.identity.subtype == "p3dx-sh"
    bench.run(0.3)
    assert not bench.states[-1][0].motors_enabled


def test_junk_before_every_reply_is_skipped() -> None:
    junk = b"\x00\xfa\xfa\xfb\x05junk\xfa\xfb\x02\xff" + b"WMS2\r"

    def add_junk(data: bytes) -> bytes:
        return junk + data

    bench = Bench(DriverCore(link="tcp"), sh_firmware(), to_core=add_junk)
    ev = bench.connect()
    assert ev.config is not None
    bench.run(1.0)
    assert len(bench.states) >= 9
    assert bench.core.counters()["skipped_bytes"] >= len(junk)


def test_wrong_baud_first_hunts_the_robots_rate() -> None:
    # The robot's FLASH HostBaud is 19200; the driver starts at 9600 and finds it.
    fw = sh_firmware(link="serial", default_baud=19200)
    bench = Bench(DriverCore(link="serial"), fw)
    ev = bench.connect()
    assert ev.identity.subtype == "p3dx-sh"
    assert bench.core.stats.no_reply >= 2
    bauds = [b for _, b, c in bench.sent(P.Pulse)]
    assert 19200 in bauds
    # then the usual switch to 38400 (greater than 19200)
    assert ev.baud == 38400 and fw.host_baud == 38400


def test_robot_left_open_at_38400_is_closed_by_the_sweep() -> None:
    # A crashed client left the robot open and streaming at 38400; the driver starts at 9600.
    fw = sh_firmware(link="serial")
    fw.feed(P.Sync(0).encode() + P.Sync(1).encode() + P.Sync(2).encode() + P.Open(1).encode()
            + P.HostBaud(2).encode(), 0.0)
    assert fw.host_baud == 38400 and fw.state == "open"
    bench = Bench(DriverCore(link="serial"), fw)
    ev = bench.connect()
    closes = {b for _, b, c in bench.sent(P.Close) if c == P.Close(1)}
    assert closes >= {9600, 19200, 38400, 57600, 115200}  # ARIA's CLOSE at every baud
    assert ev.baud == 38400
    assert bench.t < 5.0


def test_silent_robot_fails_with_reason_after_aria_attempts() -> None:
    bench = Bench(DriverCore(link="tcp"), None)
    bench.run(30.0, until=lambda: bench.core.closed)
    (failed,) = bench.of(ConnectFailed)
    assert "no reply" in failed.reason and "6 attempts" in failed.reason
    assert failed.t == pytest.approx(6.0, abs=0.05)  # 6 × 1 s SYNC0 waits
    syncs = [c for _, _, c in bench.tx if c == P.Pulse()]
    assert len(syncs) == 6
    # after the 4th unanswered attempt, OPEN 1 "dislodges" a synced robot before each SYNC0
    assert [c for _, _, c in bench.tx].count(P.Open(1)) == 2


def test_silent_serial_robot_tries_every_baud_then_fails() -> None:
    bench = Bench(DriverCore(link="serial"), None)
    bench.run(30.0, until=lambda: bench.core.closed)
    (failed,) = bench.of(ConnectFailed)
    assert "baud" in failed.reason
    sync_bauds = {b for _, b, c in bench.tx if c == P.Pulse()}
    assert sync_bauds == {9600, 19200, 38400, 57600, 115200}


def test_unknown_subtype_is_refused_unless_params_are_given() -> None:
    bench = Bench(DriverCore(link="tcp"), sh_firmware(subtype="p3at-sh"))
    bench.run(5.0, until=lambda: bench.core.closed)
    (failed,) = bench.of(ConnectFailed)
    assert "p3at-sh" in failed.reason and "params" in failed.reason
    assert bench.tx[-1][2] == P.Close(1)
    assert not bench.of(Connected)

    given = Bench(DriverCore(SH, link="tcp"), sh_firmware(subtype="p3at-sh"))
    ev = given.connect()
    assert ev.identity.subtype == "p3at-sh" and ev.params is SH


def test_subtype_chooses_params() -> None:
    bench = Bench(DriverCore(link="tcp"), Firmware(DX))
    ev = bench.connect()
    assert ev.params.subtype == "p3dx" and ev.params.dist_conv_factor == pytest.approx(0.485)
    # ARIA's accessory variants use their family's values; the SYNC2 subtype is lowercased
    bench = Bench(DriverCore(link="tcp"), sh_firmware(subtype="P3DX-SH-LMS500"))
    ev = bench.connect()
    assert ev.identity.subtype == "p3dx-sh-lms500" and ev.params.subtype == "p3dx-sh"


# ---------------------------------------------------------------------------------------------
# Odometry and state


def _drive(bench: Bench, v: float, w: float) -> None:
    def controller(b: Bench, state: RobotState) -> None:
        b.core.set_velocity(v, w, b.t)

    bench.core.enable_motors(bench.t)
    bench.controller = controller


@pytest.mark.parametrize("params", [SH, DX], ids=["p3dx-sh", "p3dx"])
def test_odometry_matches_truth_over_a_long_drive_that_wraps_the_counters(params) -> None:
    start = (3.0, -2.0, 0.7)
    fw = Firmware(params, start_pose=start)
    core = DriverCore(link="tcp", initial_pose=start)
    bench = Bench(core, fw)
    bench.connect()
    _drive(bench, 1.2, 0.04)  # a 30 m circle at the top speed
    bench.run(150.0)
    assert len(bench.states) > 1400
    raw_x = [s.sip.xpos for s, _ in bench.states]
    wraps = sum(1 for a, b in zip(raw_x, raw_x[1:], strict=False) if abs(b - a) > 0x4000)
    assert wraps >= 2
    unit = params.dist_conv_factor / 1000.0
    worst_xy = max(math.hypot(s.x - tx, s.y - ty) for s, (tx, ty, _) in bench.states)
    worst_yaw = max(abs(math.remainder(s.yaw - tyaw, 2 * math.pi))
                    for s, (_, _, tyaw) in bench.states)
    assert worst_xy <= 1.5 * unit  # half a unit per axis
    assert worst_yaw <= 0.6 * params.angle_conv_factor
    # and it really went around: 180 m travelled
    assert sum(s.v for s, _ in bench.states) * 0.1 > 150


def test_velocities_match_truth_within_quantisation() -> None:
    fw = sh_firmware()
    bench = Bench(DriverCore(link="tcp"), fw)
    bench.connect()
    _drive(bench, 0.4, -0.5)
    bench.run(4.0)
    st = bench.states[-1][0]
    _, _, _, u, w = fw.true_state(st.t)
    # u, w of eq. (1) are of the offset point; the axle centre moves at the same u and w
    assert st.v == pytest.approx(u, abs=0.001)
    assert st.w == pytest.approx(w, abs=math.radians(0.06))
    assert st.left == pytest.approx(u - w * SH.half_axle_m, abs=0.001)
    assert st.right == pytest.approx(u + w * SH.half_axle_m, abs=0.001)
    assert st.moving and st.sip.packet_id == 0x33
    assert st.motors_enabled and not st.estop
    assert 10.0 < st.battery_v <= 13.0


def test_state_before_connected_is_not_an_event_and_pose_starts_at_initial_pose() -> None:
    fw = sh_firmware(start_pose=(0.0, 0.0, 1.0))
    bench = Bench(DriverCore(link="tcp", initial_pose=(5.0, 6.0, -0.5)), fw)
    bench.connect()
    first = next(e for e in bench.events if isinstance(e, State | Connected))
    assert isinstance(first, Connected)
    bench.run(0.5)
    st = bench.states[-1][0]
    assert (st.x, st.y, st.yaw) == pytest.approx((5.0, 6.0, -0.5), abs=1e-9)


# ---------------------------------------------------------------------------------------------
# Commands


def _connected(**kw: object) -> Bench:
    fw = sh_firmware(**kw)
    bench = Bench(DriverCore(link="tcp", command_timeout=None), fw)
    bench.connect()
    bench.run(0.2)
    return bench


def test_enable_and_disable_motors_show_in_flags() -> None:
    bench = _connected()
    assert not bench.states[-1][0].motors_enabled
    assert bench.core.enable_motors(bench.t)
    bench.run(0.3)
    assert bench.states[-1][0].motors_enabled
    assert bench.core.disable_motors(bench.t)
    bench.run(0.3)
    assert not bench.states[-1][0].motors_enabled


def test_set_velocity_drives_the_robot_and_goes_out_at_once() -> None:
    bench = _connected()
    bench.core.enable_motors(bench.t)
    bench.core.set_velocity(0.3, 0.2, bench.t)
    out = bench.core.poll(bench.t)
    assert out == P.Enable(1).encode() + P.Vel(300).encode() + P.RVel(11).encode()
    bench._to_fw(out, bench.t)
    bench.run(5.0)
    st = bench.states[-1][0]
    # the plant's steady state: u = uc / theta4, w = wc / theta6 (rounded to 11 deg/s)
    assert st.v == pytest.approx(0.3 / SH.theta[3], rel=0.03)
    assert st.w == pytest.approx(math.radians(11) / SH.theta[5], rel=0.05)


def test_velocity_beyond_limits_keeps_its_arc_and_is_counted() -> None:
    """Both speeds scaled by one factor: the arc v / w is the one asked for, and the nearer
    limit is reached (clamped apart, (5, -20) gave 1.2 m/s and -300 deg/s: another arc)."""
    bench = _connected()
    core = bench.core
    core.enable_motors(bench.t)
    core.set_velocity(5.0, -20.0, bench.t)
    bench.run(0.1)
    lim = core.limits
    assert lim is not None
    v = bench.sent(P.Vel)[-1][2].value / 1000.0
    w = math.radians(bench.sent(P.RVel)[-1][2].value)
    assert v / w == pytest.approx(5.0 / -20.0, rel=0.03)
    assert max(abs(v) / lim.trans_vel_max_mps, abs(w) / lim.rot_vel_max_radps) == pytest.approx(
        1.0, abs=0.01)
    assert core.stats.clamped == 1
    core.set_wheel_velocities(3.0, -0.1, bench.t)
    bench.run(0.1)
    vel2 = bench.sent(P.Vel2)[-1][2]
    assert vel2.left == min(127, math.floor(lim.trans_vel_max_mps * 1000 / 20))
    assert vel2.right == -5
    assert core.stats.clamped == 2
    with pytest.raises(ValueError):
        core.set_velocity(float("nan"), 0.0, bench.t)


def test_set_limits_sends_setv_and_lowers_the_clamp() -> None:
    bench = _connected()
    core = bench.core
    core.enable_motors(bench.t)
    core.set_limits(trans_vel_max=0.25, rot_accel=0.5, trans_decel=0.4, now=bench.t)
    bench.run(0.05)
    sent = [c for _, _, c in bench.tx[-3:]]
    assert sent == [P.SetV(250), P.SetA(-400), P.SetRA(29)]
    assert core.limits is not None and core.limits.trans_vel_max_mps == 0.25
    _drive(bench, 0.6, 0.0)
    bench.run(4.0)
    assert bench.sent(P.Vel)[-1][2] == P.Vel(250)
    assert bench.states[-1][0].v == pytest.approx(0.25 / SH.theta[3], rel=0.03)
    # beyond the robot's Top value: clamped to it
    core.set_limits(trans_vel_max=9.0, now=bench.t)
    assert core.limits.trans_vel_max_mps == pytest.approx(SH.trans_vel_top_mps)
    with pytest.raises(ValueError):
        core.set_limits(trans_vel_max=-1.0, now=bench.t)


def test_wheel_velocities_drive_each_wheel() -> None:
    bench = _connected()
    bench.core.enable_motors(bench.t)

    def controller(b: Bench, state: RobotState) -> None:
        b.core.set_wheel_velocities(0.2, 0.4, b.t)

    bench.controller = controller
    bench.run(5.0)
    assert bench.sent(P.Vel2)[-1][2] == P.Vel2(10, 20)
    st = bench.states[-1][0]
    v_cmd, w_cmd = 0.3, 0.2 / (2 * SH.half_axle_m)
    assert st.v == pytest.approx(v_cmd / SH.theta[3], rel=0.03)
    assert st.w == pytest.approx(w_cmd / SH.theta[5], rel=0.06)


def test_stop_and_e_stop() -> None:
    def stop_time(method: str) -> float:
        bench = _connected()
        bench.core.enable_motors(bench.t)
        bench.core.set_velocity(0.6, 0.0, bench.t)
        bench.run(4.0)
        assert bench.states[-1][0].v > 0.55
        getattr(bench.core, method)(bench.t)
        t0 = bench.t
        bench.run(3.0, until=lambda: bench.states[-1][0].v < 0.01)
        assert bench.states[-1][0].v < 0.01
        return bench.t - t0

    normal = stop_time("stop")
    emergency = stop_time("e_stop")
    # the firmware ramps down at TransDecel; the plant lags a few tenths behind
    assert 0.6 / SH.trans_decel_mps2 <= normal <= 0.6 / SH.trans_decel_mps2 + 0.8
    assert emergency < normal / 2


def test_sonar_readings_have_poses_and_can_be_switched_off() -> None:
    bench = _connected()
    st = bench.states[-1][0]
    assert st.sonar_enabled and st.sonar
    r = st.sonar[0]
    assert r.range_m == pytest.approx(SH.sonar_max_range_m)
    assert (r.x_m, r.y_m, r.th_rad) == SH.sonar_poses[r.number]
    assert st.sonar_ranges[r.number] == r.range_m
    bench.core.sonar(False, bench.t)
    bench.run(0.5)
    st = bench.states[-1][0]
    assert not st.sonar_enabled and not st.sonar


def test_move_and_turn_to() -> None:
    fw = sh_firmware(start_pose=(0.0, 0.0, 0.3))
    bench = Bench(DriverCore(link="tcp", command_timeout=None, initial_pose=(1.0, 1.0, 2.0)), fw)
    bench.connect()
    core = bench.core
    core.enable_motors(bench.t)
    core.move(0.5, bench.t)
    bench.run(6.0)
    st = bench.states[-1][0]
    assert math.hypot(st.x - 1.0, st.y - 1.0) == pytest.approx(0.5, abs=0.02)
    assert st.v == pytest.approx(0.0, abs=0.005)
    assert bench.sent(P.Move)[-1][2] == P.Move(500)
    core.turn_to(-2.5, bench.t)  # in the driver's frame (initial yaw 2.0 = robot heading 0.3)
    bench.run(6.0)
    assert math.remainder(bench.states[-1][0].yaw + 2.5, 2 * math.pi) == pytest.approx(
        0.0, abs=math.radians(1.5))
    heads = [t for t, _, c in bench.sent(P.Head)]
    assert len(heads) >= 10  # HEAD is refreshed every 500 ms like VEL


def test_reset_odometry_is_client_side() -> None:
    bench = _connected()
    _drive(bench, 0.3, 0.0)
    bench.run(2.0)
    bench.core.reset_odometry((1.0, 2.0, 0.5), bench.t)
    bench.controller = None
    bench.core.stop(bench.t)
    bench.run(0.01)
    n = len(bench.states)
    bench.run(3.0)
    st0, st1 = bench.states[n][0], bench.states[-1][0]
    assert not bench.sent(P.SetO)
    # it carries on from the new pose, along the new heading
    assert math.atan2(st1.y - 2.0, st1.x - 1.0) == pytest.approx(0.5, abs=0.01)
    assert math.hypot(st0.x - 1.0, st0.y - 2.0) < 0.1


def test_send_any_command_and_motion_commands_become_the_setpoint() -> None:
    bench = _connected()
    core = bench.core
    core.send(P.Enable(1), bench.t)
    core.send(P.Vel(150), bench.t)
    bench.run(3.0)
    vels = [c for _, _, c in bench.sent(P.Vel)]
    assert vels.count(P.Vel(150)) >= 5  # refreshed, not replaced
    assert bench.states[-1][0].v == pytest.approx(0.15 / SH.theta[3], rel=0.03)
    core.send(P.DigOut(0x0F, 0x05), bench.t)
    bench.run(0.3)
    assert bench.states[-1][0].sip.digout == 0x05
    with pytest.raises(TypeError):
        core.send(b"\xfa\xfb", bench.t)  # type: ignore[arg-type]


def test_commands_are_dropped_and_counted_when_not_connected() -> None:
    core = DriverCore(link="tcp")
    assert core.set_velocity(0.1, 0.0, 0.0) is False
    assert core.enable_motors(0.0) is False
    assert core.stats.dropped_commands == 2
    assert core.poll(0.0) == b""


# ---------------------------------------------------------------------------------------------
# Safety


def _gaps(times: list[float]) -> float:
    return max(b - a for a, b in zip(times, times[1:], strict=False))


def test_keepalive_refreshes_setpoint_and_the_watchdog_never_trips() -> None:
    bench = _connected()
    core = bench.core
    core.enable_motors(bench.t)
    core.set_velocity(0.2, 0.0, bench.t)  # once, never again (command timeout is off)
    t0 = bench.t
    bench.run(10.0)
    fw = bench.fw
    assert fw is not None and fw.stats.watchdog_stops == 0
    vel_times = [t for t, _, c in bench.sent(P.Vel) if t >= t0]
    assert _gaps(vel_times) <= 0.5 + 1e-6 and len(vel_times) >= 20
    assert bench.states[-1][0].v > 0.19
    # idle: PULSE when nothing else was sent
    core.disable_motors(bench.t)
    t1 = bench.t
    bench.run(5.0)
    times = [t for t, _, _ in bench.tx if t >= t1]
    assert _gaps(times) <= 0.5 + 1e-6
    assert core.stats.pulses >= 9
    assert fw.stats.watchdog_stops == 0


def test_command_timeout_stops_the_robot_and_says_so() -> None:
    fw = sh_firmware()
    bench = Bench(DriverCore(link="tcp"), fw)
    bench.connect()
    core = bench.core
    core.enable_motors(bench.t)
    ticks = 0

    def controller(b: Bench, state: RobotState) -> None:
        nonlocal ticks
        ticks += 1
        if ticks <= 20:  # the program "hangs" after 2 s
            b.core.set_velocity(0.4, 0.1, b.t)

    bench.controller = controller
    bench.run(2.5)
    assert not bench.of(CommandTimeout)
    t_last = bench.sent(P.Vel)[-1][0]
    bench.run(3.5)
    (timeout,) = bench.of(CommandTimeout)
    assert timeout.t == pytest.approx(t_last + 0.6, abs=0.11)
    assert timeout.idle_s >= 0.6
    assert core.stats.command_timeouts == 1
    after = [c for t, _, c in bench.tx if t >= timeout.t]
    assert after[:2] == [P.Vel(0), P.RVel(0)]
    assert bench.states[-1][0].v == pytest.approx(0.0, abs=0.005)
    assert fw.stats.watchdog_stops == 0  # the driver stopped it, not the watchdog


def test_command_timeout_can_be_configured_or_switched_off() -> None:
    for timeout, expected in ((None, 0), (1.5, 1)):
        bench = Bench(DriverCore(link="tcp", command_timeout=timeout), sh_firmware())
        bench.connect()
        bench.core.enable_motors(bench.t)
        bench.core.set_velocity(0.2, 0.0, bench.t)
        t0 = bench.t
        bench.run(3.0)
        got = bench.of(CommandTimeout)
        assert len(got) == expected
        if got:
            assert got[0].t - t0 == pytest.approx(1.5, abs=0.11)
    with pytest.raises(ValueError):
        DriverCore(command_timeout=0.0)


def test_sip_pause_gives_lost_then_reconnected_with_motors_off() -> None:
    fw = sh_firmware(sip_pause=(6.0, 2.0))
    bench = Bench(DriverCore(link="tcp"), fw)
    bench.connect()
    _drive(bench, 0.3, 0.0)
    bench.run(12.0)
    (lost,) = bench.of(Lost)
    assert "no SIP" in lost.reason
    assert lost.t == pytest.approx(6.0 + 0.8, abs=0.15)
    assert lost.state is not None and lost.state.stale
    (again,) = bench.of(Reconnected)
    assert 8.0 <= again.t <= 9.0
    assert bench.core.stats.lost == 1 and bench.core.stats.reconnects == 1
    # stop + ENABLE 0 went out at once when the link was lost, and nothing enabled them again
    at_loss = [c for t, _, c in bench.tx if t == lost.t]
    assert at_loss[:3] == [P.Vel(0), P.RVel(0), P.Enable(0)]
    after = [s for s, _ in bench.states if s.t > again.t]
    assert after and not any(s.motors_enabled for s in after)
    # the pose carries on from where it was (no jump back to the raw counters)
    before = [s for s, _ in bench.states if s.t <= lost.t][-1]
    assert math.hypot(after[0].x - before.x, after[0].y - before.y) < 0.05
    assert not after[0].stale


def test_controller_reset_packet_drops_the_link() -> None:
    bench = Bench(DriverCore(link="tcp"), sh_firmware())
    bench.connect()
    bench.run(0.5)
    bench.events.extend(bench.core.feed(P.Unknown(0xFF).encode(), bench.t))
    (lost,) = bench.of(Lost)
    assert "controller reset" in lost.reason
    bench.run(3.0)
    assert bench.of(Reconnected)


def test_one_percent_corrupt_bytes_lose_proportional_sips_and_never_crash() -> None:
    rng = random.Random(7)
    armed = False

    def corrupt(data: bytes) -> bytes:
        if not armed:
            return data
        b = bytearray(data)
        for i in range(len(b)):
            if rng.random() < 0.01:
                b[i] ^= 1 << rng.randrange(8)
        return bytes(b)

    fw = sh_firmware()
    bench = Bench(DriverCore(link="tcp"), fw, to_core=corrupt)
    bench.connect()
    bench.core.sonar(False, bench.t)
    bench.run(0.5)
    armed = True
    sent0, got0 = fw.stats.sips, bench.core.stats.sips
    bench.run(300.0)
    sent = fw.stats.sips - sent0
    got = bench.core.stats.sips - got0
    # a SIP survives when none of its bytes is hit
    expected = 0.99 ** len(bench.states[-1][0].sip.encode())
    assert sent > 2900
    assert got / sent == pytest.approx(expected, abs=0.03)
    assert bench.core.counters()["bad_checksums"] > 0.5 * (sent - got)
    assert bench.core.connected


class WorldRobot:
    """Robot 0 of an emulator `World` (with its link faults) in the place of a firmware."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.fw = world.robot(0)

    def feed(self, data: bytes, t: float) -> bytes:
        return self.world.feed(0, data, t)

    def advance(self, t: float) -> bytes:
        return self.world.advance(t)[0]

    def next_deadline(self) -> float:
        return self.world.next_deadline()

    def true_pose(self, t: float) -> tuple[float, float, float]:
        return self.fw.true_pose(t)

    @property
    def host_baud(self) -> int:
        return self.fw.host_baud


def test_emulator_link_flipping_one_percent_of_bits_both_ways() -> None:
    world = World([RobotSpec(faults=Faults(flip_p=0.01))], seed=3)
    robot = WorldRobot(world)
    bench = Bench(DriverCore(link="tcp"), robot)  # type: ignore[arg-type]
    bench.connect(timeout=60.0)
    _drive(bench, 0.3, 0.1)
    sent0, got0 = robot.fw.stats.sips, bench.core.stats.sips
    bench.run(100.0)
    sent = robot.fw.stats.sips - sent0
    got = bench.core.stats.sips - got0
    lengths = [len(s.sip.encode()) for s, _ in bench.states[-200:]]
    expected = 0.99 ** (sum(lengths) / len(lengths))
    assert got / sent == pytest.approx(expected, abs=0.06)
    assert bench.core.counters()["bad_checksums"] > 0
    # whatever was lost, the driver came back each time and is driving
    assert len(bench.of(Reconnected)) == len(bench.of(Lost))
    assert bench.states[-1][0].t > bench.t - 1.0


# ---------------------------------------------------------------------------------------------
# Shutdown


def test_close_sends_stop_enable0_then_close1() -> None:
    bench = _connected()
    core = bench.core
    core.enable_motors(bench.t)
    core.set_velocity(0.3, 0.0, bench.t)
    bench.run(1.0)
    t0 = bench.t
    n0 = len(bench.tx)
    core.close(t0)
    bench.run(1.0, until=lambda: core.closed)
    after = [(t, c) for t, _, c in bench.tx[n0:]]
    assert [c for _, c in after] == [P.Vel(0), P.RVel(0), P.Enable(0), P.Close(1)]
    assert after[-1][0] - t0 == pytest.approx(0.1)
    assert core.closed and bench.fw is not None and bench.fw.state == "wait"
    # a new connection works at once
    again = Bench(DriverCore(link="tcp"), bench.fw)
    again.t = bench.t
    again.connect()
    assert again.t - bench.t < 0.5


# ---------------------------------------------------------------------------------------------
# By hand: SIP → pose arithmetic (PROTOCOL.md 4.2) and input robustness


def _hand_connected(params=SH, **kw: object) -> DriverCore:
    core = DriverCore(params, link="tcp", **kw)  # type: ignore[arg-type]
    core.start(0.0)
    core.poll(0.0)
    core.feed(P.SyncReply(0).encode() + P.SyncReply(1).encode()
              + P.Sync2Reply("Hand", "Pioneer", params.subtype).encode(), 0.0)
    core.poll(0.1)
    events = core.feed(P.Config.filled(sip_cycle=100).encode(), 0.1)
    assert any(isinstance(e, Connected) for e in events), events
    return core


def _sip(x: int, y: int, th: int, **kw: object) -> bytes:
    return P.Sip(0x32, x & 0xFFFF, y & 0xFFFF, th, **kw).encode()  # type: ignore[arg-type]


def _feed_steps(feed: Callable[[int, int, int, float], None], steps, start, signed_heading,
                flag_bit15) -> tuple[int, int, int]:  # noqa: ANN001
    x, y, th = start
    t = 0.2
    feed(x, y, th, t)
    ux = uy = uth = 0
    for dx, dy, dth in steps:
        ux, uy, uth = ux + dx, uy + dy, uth + dth
        raw_th = (th + uth) % 4096
        if signed_heading and raw_th >= 2048:
            raw_th -= 4096  # MobileSim's −2048..2048 form
        hi = 0x8000 if flag_bit15 else 0  # bit 15 is ignored
        t += 0.1
        feed(((x + ux) % 0x8000) | hi, ((y + uy) % 0x8000) | hi, raw_th, t)
    return ux, uy, uth


def _assert_pose(pose: tuple[float, float, float], th: int, ux: int, uy: int, uth: int,
                 dist: float = 1.0) -> None:
    # the first SIP defines the frame: heading th there reads 0
    a = -th * SH.angle_conv_factor
    ex = (math.cos(a) * ux - math.sin(a) * uy) * dist / 1000.0
    ey = (math.sin(a) * ux + math.cos(a) * uy) * dist / 1000.0
    assert pose[0] == pytest.approx(ex, abs=1e-9)
    assert pose[1] == pytest.approx(ey, abs=1e-9)
    assert math.remainder(pose[2] - uth * SH.angle_conv_factor, 2 * math.pi) == \
        pytest.approx(0.0, abs=1e-9)


_START = st.tuples(st.integers(0, 0x7FFF), st.integers(0, 0x7FFF), st.integers(0, 4095))


@settings(max_examples=60, deadline=None)
@given(
    steps=st.lists(st.tuples(st.integers(-4000, 4000), st.integers(-4000, 4000),
                             st.integers(-2000, 2000)), min_size=1, max_size=40),
    start=_START, signed_heading=st.booleans(), flag_bit15=st.booleans(),
)
def test_odometry_integrates_unwrapped_counter_deltas(steps, start, signed_heading, flag_bit15):
    # The integrator alone, with steps up to an eighth of the counter range (far beyond what
    # a robot does in a cycle: the driver's false-frame guard would drop those SIPs).
    from p3dx.driver.odometry import Odometry

    odo = Odometry()

    def feed(x: int, y: int, th: int, t: float) -> None:
        odo.update(x, y, th, SH.dist_conv_factor, SH.angle_conv_factor)

    ux, uy, uth = _feed_steps(feed, steps, start, signed_heading, flag_bit15)
    _assert_pose(odo.pose, start[2], ux, uy, uth)


@settings(max_examples=40, deadline=None)
@given(
    # what a p3dx-sh can do in one 100 ms cycle: 0.12 m, 30 degrees (340 units)
    steps=st.lists(st.tuples(st.integers(-80, 80), st.integers(-80, 80),
                             st.integers(-340, 340)), min_size=1, max_size=40),
    start=_START, signed_heading=st.booleans(), flag_bit15=st.booleans(),
)
def test_pose_integrates_unwrapped_counter_deltas(steps, start, signed_heading, flag_bit15):
    core = _hand_connected()

    def feed(x: int, y: int, th: int, t: float) -> None:
        core.feed(_sip(x, y, th), t)

    ux, uy, uth = _feed_steps(feed, steps, start, signed_heading, flag_bit15)
    state = core.state
    assert state is not None and core.counters()["implausible_sips"] == 0
    _assert_pose(state.pose, start[2], ux, uy, uth)


def test_rot_vel_from_wheels_when_the_sip_has_no_rotvel() -> None:
    core = _hand_connected()
    core.feed(_sip(0, 0, 0, l_vel=-100, r_vel=100), 0.2)
    st_ = core.state
    assert st_ is not None and st_.sip.rotvel is None
    assert st_.w == pytest.approx(100 * SH.diff_conv_factor)  # (R − L)/2 × DiffConv
    assert st_.v == 0.0
    core.feed(_sip(0, 0, 0, l_vel=100, r_vel=300, grip_state=0, anport=0, analog=0, digin=0,
                   digout=0, battery_x10=131, charge_state=0, rotvel=-123), 0.3)
    st_ = core.state
    assert st_.w == pytest.approx(math.radians(-12.3))
    assert st_.v == pytest.approx(0.2)
    assert st_.battery_v == pytest.approx(13.1)


def test_bits_of_stall_bumpers_and_flags() -> None:
    core = _hand_connected()
    core.feed(_sip(0, 0, 0, stall_bumpers=0x0101 | (0b10100 << 9) | (0b11 << 1),
                   flags=0x0001 | 0x0020, battery=121), 0.2)
    s = core.state
    assert s is not None
    assert s.stall_left and s.stall_right and s.stalled
    assert s.front_bumpers == 0b10100 and s.rear_bumpers == 0b11
    assert s.motors_enabled and s.estop and not s.sonar_enabled
    assert s.battery_v == pytest.approx(12.1)


@settings(max_examples=80, deadline=None)
@given(chunks=st.lists(st.binary(max_size=300), max_size=20), in_handshake=st.booleans())
def test_random_bytes_never_crash_the_core(chunks, in_handshake):
    core = DriverCore(link="serial")
    if in_handshake:
        core.start(0.0)
    else:
        core = _hand_connected()
    t = 0.2
    for chunk in chunks:
        core.feed(chunk, t)
        core.poll(t)
        t += 0.037
    core.feed(_sip(1, 2, 3) + bytes(chunks[0] if chunks else b"") + _sip(4, 5, 6), t)
    core.poll(t + 5.0)


@given(st.sampled_from([None, ("vel", 0), ("vel", -300), ("vel2", (3, -4))]),
       st.sampled_from([None, ("rvel", 0), ("rvel", 25), ("head", 90)]))
def test_the_refresh_numbers_are_those_of_the_refresh_commands(trans, rot) -> None:  # noqa: ANN001
    """The reader's deadline asks which commands a keep-alive would re-send by number only
    (without making them); it must name exactly those the refresh sends."""
    core = DriverCore()
    core._trans, core._rot = trans, rot
    assert core._refresh_numbers() == tuple(c.number for c in core._refresh_commands())
