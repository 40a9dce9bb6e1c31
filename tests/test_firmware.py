"""The emulated ARCOS firmware core, sans-I/O: handshake, commands, watchdog, SIPs, plant."""

from __future__ import annotations

import math

import numpy as np
import pytest
from aria_client import Odometry
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx import protocol as P
from p3dx.control.model import step as model_step
from p3dx.emulator.firmware import Firmware, beam_range
from p3dx.params import builtin_params

PRM = builtin_params("p3dx-sh")
HALF_AXLE_MM = 1.0 / 0.0056


def handshake(fw: Firmware, t: float = 0.0) -> list[object]:
    dec = P.Decoder("robot")
    out = []
    for step in (0, 1, 2):
        out += dec.feed(fw.feed(P.Sync(step).encode(), t))
    return out


def opened(t: float = 0.0, enable: bool = True, **kw: object) -> Firmware:
    fw = Firmware(PRM, **kw)  # type: ignore[arg-type]
    handshake(fw, t)
    fw.feed(P.Open(1).encode(), t)
    if enable:
        fw.feed(P.Enable(1).encode(), t)
    return fw


def collect(fw: Firmware, until: float, every: list[bytes] | None = None
            ) -> list[tuple[float, object]]:
    """Packets from advance() up to ``until``; ``every`` bytes are fed after each SIP."""
    dec = P.Decoder("robot")
    got = []
    while fw.next_deadline() <= until + 1e-9:
        t = fw.next_deadline()
        for p in dec.feed(fw.advance(t)):
            got.append((t, p))
        for data in every or ():
            fw.feed(data, t)
    return got


def sips_of(packets: list[tuple[float, object]]) -> list[tuple[float, P.Sip]]:
    return [(t, p) for t, p in packets if isinstance(p, P.Sip)]


# --- handshake and sessions -------------------------------------------------------------


def test_handshake_replies_exactly() -> None:
    fw = Firmware(PRM, name="Pioneer3")
    assert fw.feed(bytes.fromhex("fafb03000000"), 0.0) == bytes.fromhex("fafb03000000")
    assert fw.feed(bytes.fromhex("fafb03010001"), 0.0) == bytes.fromhex("fafb03010001")
    # vectors.json SYNC2_REPLY_p3dx_sh: name Pioneer3, type Pioneer, subtype p3dx-sh
    assert fw.feed(bytes.fromhex("fafb03020002"), 0.0) == bytes.fromhex(
        "fafb1c0250696f6e656572330050696f6e65657200703364782d73680073f0")
    assert fw.state == "synced"
    assert fw.advance(10.0) == b"" and fw.next_deadline() == math.inf  # no SIPs before OPEN


def test_name_and_subtype_are_configurable() -> None:
    fw = Firmware(builtin_params("p3dx"), name="alpha")
    reply = handshake(fw)[-1]
    assert reply == P.Sync2Reply("alpha", "Pioneer", "p3dx")


def test_modem_string_and_garbage_are_skipped() -> None:
    fw = Firmware(PRM)
    out = fw.feed(b"WMS2\r" + b"\x00\xfa\x13" + P.Sync(0).encode(), 0.0)
    assert out == P.Sync(0).encode()
    assert fw.decoder_stats.skipped_bytes >= 8


def test_out_of_order_sync_restarts_at_sync0() -> None:
    fw = Firmware(PRM)
    assert fw.feed(P.Sync(1).encode(), 0.0) == b""  # SYNC1 first: ignored
    assert fw.feed(P.Sync(0).encode(), 0.0) == P.Sync(0).encode()
    assert fw.feed(P.Sync(2).encode(), 0.0) == b""  # SYNC2 instead of SYNC1: back to the start
    assert fw.feed(P.Sync(1).encode(), 0.0) == b""
    assert fw.feed(P.Sync(0).encode(), 0.0) == P.Sync(0).encode()
    assert fw.feed(P.Sync(1).encode(), 0.0) == P.Sync(1).encode()
    # A client that lost the SYNC1 reply starts over with SYNC0: answered.
    assert fw.feed(P.Sync(0).encode(), 0.0) == P.Sync(0).encode()
    assert fw.feed(P.Sync(1).encode(), 0.0) == P.Sync(1).encode()
    assert isinstance(P.decode_packet(fw.feed(P.Sync(2).encode(), 0.0)), P.Sync2Reply)


@pytest.mark.parametrize("open_cmd", [P.Open(1), P.Open()])
def test_open_starts_sips_every_cycle(open_cmd: P.Open) -> None:
    fw = Firmware(PRM)
    handshake(fw)
    fw.feed(open_cmd.encode(), 0.25)
    assert fw.state == "open"
    assert fw.next_deadline() == pytest.approx(0.35)
    sips = sips_of(collect(fw, 1.25))
    assert [round(t, 6) for t, _ in sips] == [round(0.35 + 0.1 * k, 6) for k in range(10)]
    assert all(s.packet_id == 0x32 for _, s in sips)  # not moving
    assert sips[0][1].flags & 1 == 0  # motors disabled until ENABLE


@pytest.mark.parametrize("close_cmd", [P.Close(1), P.Close()])
def test_close_ends_session_and_a_new_one_starts_on_the_same_link(close_cmd: P.Close) -> None:
    fw = opened(link="serial")
    fw.feed(P.Vel(400).encode() + P.HostBaud(2).encode() + P.SetV(200).encode(), 0.0)
    assert fw.host_baud == 38400 and fw.trans_vel_max == pytest.approx(0.2)
    collect(fw, 1.0)
    fw.feed(close_cmd.encode(), 1.0)
    assert fw.state == "wait" and not fw.motors_enabled
    assert fw.host_baud == 9600  # default baud again
    assert fw.trans_vel_max == PRM.trans_vel_max_mps  # FLASH defaults restored
    assert fw.next_deadline() == math.inf and fw.advance(5.0) == b""
    assert fw.setpoints == (0.0, 0.0)
    replies = handshake(fw, 1.5)
    assert [type(r) for r in replies] == [P.SyncReply, P.SyncReply, P.Sync2Reply]
    fw.feed(P.Open(1).encode(), 1.5)
    assert fw.state == "open" and fw.stats.sessions == 2
    assert sips_of(collect(fw, 1.7))


def test_robot_already_open_keeps_streaming_until_closed() -> None:
    # ARIA sends SYNC0 to a robot left open: it is a PULSE; the SIPs (0x32) keep coming, ARIA
    # answers them with CLOSE 1 and starts over.
    fw = opened(enable=False)
    assert fw.feed(P.Sync(0).encode(), 0.05) == b""
    assert sips_of(collect(fw, 0.3))
    fw.feed(P.Close(1).encode(), 0.3)
    assert fw.state == "wait"
    assert fw.feed(P.Sync(0).encode(), 0.4) == P.Sync(0).encode()


def test_config_reply_has_every_field() -> None:
    for link, reset_baud in (("serial", 2), ("tcp", 0)):
        fw = opened(link=link, name="emu7", serial_number="SN42")
        fw.feed(P.SetA(-250).encode(), 0.0)
        cfg = P.decode_packet(fw.feed(P.ConfigRequest(1).encode(), 0.0))
        assert isinstance(cfg, P.Config)
        assert all(getattr(cfg, n) is not None for n, _ in P.CONFIG_FIELDS)
        assert (cfg.robot_type, cfg.subtype, cfg.name, cfg.serial) == (
            "Pioneer", "p3dx-sh", "emu7", "SN42")
        assert cfg.trans_vel_top == 1200 and cfg.rot_vel_top == 300
        assert cfg.trans_accel_top == 2000 and cfg.rot_accel_top == 300
        assert cfg.trans_vel_max == round(PRM.trans_vel_max_mps * 1000)
        assert cfg.rot_vel_max == round(math.degrees(PRM.rot_vel_max_radps))
        assert cfg.trans_accel == 300 and cfg.trans_decel == 250
        assert cfg.rot_accel == 100 and cfg.rot_decel == 100
        assert cfg.sip_cycle == 100 and cfg.watchdog == 2000 and cfg.host_baud == 0
        assert cfg.reset_baud == reset_baud
        assert cfg.firmware_version and cfg.sonar_cycle == 40
    # without argument too (p2os)
    assert isinstance(P.decode_packet(fw.feed(P.ConfigRequest().encode(), 0.0)), P.Config)


def test_other_commands_are_ignored_and_counted() -> None:
    fw = opened()
    frames = (P.BatteryInfo(1).encode() + P.IORequest(2).encode()
              + P.RawCommand(99, b"\x01\x02").encode() + P.Say(b"\x05\x10").encode()
              + P.make_frame(bytes((11, 0x77, 1, 2))))  # VEL with a bad argument type byte
    assert fw.feed(frames, 0.0) == b""
    assert fw.stats.ignored["BATTERYINFO"] == 1 and fw.stats.ignored["IOREQUEST"] == 1
    assert fw.stats.ignored_total == 5
    assert fw.state == "open"


@settings(max_examples=60, deadline=None)
@given(st.lists(st.binary(max_size=40), max_size=30), st.booleans())
def test_any_bytes_never_crash(chunks: list[bytes], as_frames: bool) -> None:
    fw = opened()
    t = 0.0
    for c in chunks:
        data = P.make_frame(b"\x0b" + c) if as_frames and c else c
        fw.feed(data, t)
        t += 0.07
        for p in P.Decoder("robot").feed(fw.advance(t)):
            assert not isinstance(p, P.Unknown)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(sorted(P.COMMANDS)), st.integers(-2000, 2000)),
                max_size=25))
def test_any_command_sequence_keeps_valid_sips(cmds: list[tuple[int, int]]) -> None:
    fw = opened()
    t = 0.0
    dec = P.Decoder("robot")
    for number, value in cmds:
        cls = P.COMMANDS[number]
        try:
            cmd = cls(value) if issubclass(cls, P.IntCommand | P.OptionalIntCommand) else cls()
        except (TypeError, ValueError):
            cmd = P.RawCommand(number, P.encode_int_arg(value))
        fw.feed(cmd.encode(), t)
        t += 0.13
        for p in dec.feed(fw.advance(t)):
            assert not isinstance(p, P.Unknown)
    assert dec.stats.bad_checksums == 0 and dec.stats.malformed == 0


# --- motion ---------------------------------------------------------------------------


def reference_response(cmds: list[tuple[float, float]], times: list[float], accel: float,
                       dt: float = 1e-3) -> list[float]:
    """u(t) of eq. (1) from rest, integrated finely with model.step, under the firmware's ramp
    toward each commanded speed (cmds: (time, speed), magnitude growing at ``accel``)."""
    s = np.array([PRM.a_m, 0.0, 0.0, 0.0, 0.0])
    t, setpoint, target, k = 0.0, 0.0, 0.0, 0
    out = []
    for t_obs in times:
        while t < t_obs - 1e-12:
            while k < len(cmds) and cmds[k][0] <= t + 1e-12:
                target = cmds[k][1]
                k += 1
            h = min(dt, t_obs - t)
            nxt = setpoint + max(-accel * h, min(accel * h, target - setpoint))
            s = model_step(s, [0.5 * (setpoint + nxt), 0.0], PRM.theta, PRM.a_m, h)
            setpoint, t = nxt, t + h
        out.append(float(s[3]))
    return out


def test_step_to_vel_300_follows_eq1_at_every_sip() -> None:
    fw = opened()
    fw.feed(P.Vel(300).encode(), 0.0)
    sips = sips_of(collect(fw, 3.0, every=[P.Pulse().encode()]))
    ref = reference_response([(0.0, 0.3)], [t for t, _ in sips], accel=0.3)
    for (t, sip), u in zip(sips, ref, strict=True):
        v = (sip.l_vel + sip.r_vel) / 2.0
        assert abs(v - u * 1000.0) <= 0.5 + 1e-6, (t, v, u)
        assert sip.packet_id == 0x33
    assert fw.true_state(3.0)[3] == pytest.approx(ref[-1], abs=1e-7)
    # steady state of eq. (1): u = uc / theta4
    assert ref[-1] == pytest.approx(0.3 / PRM.theta[3], abs=2e-4)


def test_plant_matches_model_step_for_constant_commands() -> None:
    fw = opened()
    fw.feed(P.SetA(2000).encode() + P.SetRA(300).encode(), 0.0)
    fw.feed(P.Vel(400).encode() + P.RVel(40).encode(), 0.0)
    # After the (short) ramps the inputs are constant: compare a long stretch with model.step.
    fw.true_state(0.5)
    s0 = np.array(fw.true_state())
    assert fw.setpoints == pytest.approx((0.4, math.radians(40)))
    fw.feed(P.Pulse().encode(), 1.75)  # keep the watchdog fed
    s1 = np.array(fw.true_state(3.5))
    ref = model_step(s0, [0.4, math.radians(40)], PRM.theta, PRM.a_m, 3.0, max_substep=1e-3)
    ref[2] = math.remainder(ref[2], 2 * math.pi)
    assert np.allclose(s1, ref, atol=1e-9)


def at(fw: Firmware, t: float) -> None:
    """Time passes to ``t`` with the watchdog fed."""
    fw.feed(P.Pulse().encode(), t)


def test_acceleration_deceleration_and_velocity_limits() -> None:
    fw = opened()
    fw.feed(P.SetA(500).encode() + P.SetA(-200).encode() + P.SetV(600).encode(), 0.0)
    assert fw.accelerations[:2] == pytest.approx((0.5, 0.2))
    fw.feed(P.Vel(1000).encode(), 0.0)
    assert fw.targets[0] == pytest.approx(0.6)  # clamped to SETV
    at(fw, 0.4)
    assert fw.setpoints[0] == pytest.approx(0.2)  # 0.5 m/s² for 0.4 s
    at(fw, 1.5)
    assert fw.setpoints[0] == pytest.approx(0.6)
    fw.feed(P.Vel(-200).encode(), 1.5)  # decelerate at 0.2 to zero, then accelerate at 0.5
    at(fw, 3.0)
    assert fw.setpoints[0] == pytest.approx(0.3)
    at(fw, 4.6)
    assert fw.setpoints[0] == pytest.approx(-0.05)
    at(fw, 6.0)
    assert fw.setpoints[0] == pytest.approx(-0.2)
    fw.feed(P.SetV(5000).encode() + P.SetA(9000).encode(), 6.0)
    assert fw.trans_vel_max == PRM.trans_vel_top_mps  # capped at the Top values
    assert fw.accelerations[0] == PRM.trans_accel_top_mps2


def test_rotation_commands_and_limits() -> None:
    fw = opened()
    fw.feed(P.RVel(50).encode(), 0.0)
    fw.true_pose(0.25)
    assert fw.setpoints[1] == pytest.approx(math.radians(25))  # 100 °/s² ramp
    fw.feed(P.Rotate(-20).encode() + P.SetRA(-50).encode(), 0.25)
    fw.true_pose(0.75)
    assert fw.setpoints[1] == pytest.approx(0.0, abs=1e-12)  # 25 °/s down at 50 °/s²
    fw.feed(P.SetRV(10).encode(), 0.75)
    assert fw.targets[1] == pytest.approx(math.radians(-10))


def test_vel2_left_high_byte() -> None:
    fw = opened()
    fw.feed(P.Vel2(-5, 10).encode(), 0.0)  # vectors: 1b f6 04
    v, w = fw.targets
    assert v == pytest.approx(0.05)
    assert w == pytest.approx(0.3 / (2 * HALF_AXLE_MM / 1000.0))


def test_motion_needs_enabled_motors() -> None:
    fw = opened(enable=False)
    fw.feed(P.Vel(300).encode(), 0.0)
    assert fw.targets == (0.0, 0.0) and fw.stats.ignored["VEL"] == 1
    fw.feed(P.Enable(1).encode() + P.Vel(300).encode(), 0.1)
    assert fw.targets[0] == pytest.approx(0.3)
    fw.feed(P.Enable(0).encode(), 0.5)
    assert fw.setpoints == (0.0, 0.0) and fw.targets == (0.0, 0.0)


def test_stop_and_e_stop() -> None:
    fw = opened()
    fw.feed(P.SetA(2000).encode() + P.Vel(500).encode(), 0.0)
    fw.true_pose(1.0)
    fw.feed(P.Stop().encode(), 1.0)
    fw.true_pose(1.5)
    assert fw.setpoints[0] == pytest.approx(0.5 - 0.3 * 0.5)  # working decel 300 mm/s²
    fw.feed(P.EStop().encode(), 1.5)
    fw.true_pose(1.6)
    assert fw.setpoints[0] == pytest.approx(0.35 - 2.0 * 0.1)  # Top decel 2 m/s²
    fw.feed(P.Vel(100).encode(), 1.6)
    assert fw.accelerations[1] == pytest.approx(0.3)  # the working value is back


def sip_pose(fw: Firmware, t: float) -> tuple[float, float, float]:
    sip = sips_of(collect(fw, t, every=[P.Pulse().encode()]))[-1][1]
    return sip.xpos, sip.ypos, sip.thpos


def test_head_dhead_and_move_loops() -> None:
    fw = opened()
    fw.feed(P.Head(90).encode(), 0.0)
    collect(fw, 4.0, every=[P.Pulse().encode()])
    assert math.degrees(fw.odometry()[2]) == pytest.approx(90.0, abs=1.0)
    assert abs(fw.true_state()[4]) < 0.01
    fw.feed(P.DHead(-45).encode(), 4.0)
    collect(fw, 8.0, every=[P.Pulse().encode()])
    assert math.degrees(fw.odometry()[2]) == pytest.approx(45.0, abs=1.0)
    x0, y0, _ = fw.odometry()
    fw.feed(P.Move(500).encode(), 8.0)
    collect(fw, 14.0, every=[P.Pulse().encode()])
    x1, y1, _ = fw.odometry()
    assert math.hypot(x1 - x0, y1 - y0) == pytest.approx(0.5, abs=0.005)
    assert math.degrees(math.atan2(y1 - y0, x1 - x0)) == pytest.approx(45.0, abs=1.5)
    fw.feed(P.Move(-200).encode(), 14.0)
    collect(fw, 19.0, every=[P.Pulse().encode()])
    assert math.hypot(*fw.odometry()[:2]) == pytest.approx(0.3, abs=0.01)


def test_seto_resets_odometry_only() -> None:
    fw = opened()
    fw.feed(P.Vel(300).encode(), 0.0)
    collect(fw, 2.0, every=[P.Pulse().encode()])
    truth = fw.true_pose()
    fw.feed(P.SetO().encode(), 2.0)
    assert fw.odometry() == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert fw.true_pose() == truth


# --- watchdog -------------------------------------------------------------------------


def test_watchdog_stops_and_resumes() -> None:
    fw = opened()
    fw.feed(P.Vel(300).encode() + P.RVel(10).encode(), 1.0)
    fw.true_pose(2.9999)
    assert fw.targets[0] == pytest.approx(0.3) and not fw.watchdog_tripped
    fw.true_pose(3.0001)
    assert fw.watchdog_tripped and fw.targets == (0.0, 0.0)
    assert fw.stats.watchdog_stops == 1
    fw.true_pose(5.0)
    assert fw.setpoints == (0.0, 0.0)
    sip = sips_of(collect(fw, 7.0))[-1][1]
    assert sip.packet_id == 0x32 and sip.l_vel == sip.r_vel == 0  # stopped
    fw.feed(P.Pulse().encode(), 7.0)  # any command: the last setpoints resume
    assert not fw.watchdog_tripped
    assert fw.targets == pytest.approx((0.3, math.radians(10)))


# --- SIP content ----------------------------------------------------------------------


def test_xpos_wraps_at_15_bits_and_unwraps_to_the_truth() -> None:
    fw = opened()
    fw.feed(P.SetA(1000).encode() + P.Vel(1200).encode(), 0.0)
    odo = Odometry(dist_conv=1.0)
    raw = []
    for _, sip in sips_of(collect(fw, 40.0, every=[P.Pulse().encode()])):
        odo.update(sip)
        raw.append(sip.xpos)
    assert max(raw) <= 0x7FFF and any(b < a for a, b in zip(raw, raw[1:], strict=False))
    x_true = fw.true_pose()[0] * 1000.0
    assert x_true > 40000.0
    # ARIA's pose is relative to the first SIP (at 0.1 s)
    assert odo.x == pytest.approx(x_true - raw[0], abs=1.0)


def test_thpos_counts_4096_a_turn_and_rotvel_in_tenths() -> None:
    fw = opened()
    fw.feed(P.RVel(60).encode(), 0.0)
    sips = [s for _, s in sips_of(collect(fw, 12.0, every=[P.Pulse().encode()]))]
    th = [s.thpos for s in sips]
    assert all(0 <= v < 4096 for v in th) and any(b < a for a, b in zip(th, th[1:], strict=False))
    last = sips[-1]
    w = fw.true_state()[4]
    assert last.rotvel == round(math.degrees(w) * 10)
    assert last.rotvel == pytest.approx(600 / PRM.theta[5], abs=2)  # steady state wc / theta6
    assert last.thpos == round(fw.odometry()[2] / (2 * math.pi) * 4096) % 4096
    # wheel speeds consistent with DiffConvFactor
    assert (last.r_vel - last.l_vel) / 2 * 0.0056 == pytest.approx(w, abs=0.002)


def test_odometry_integrates_to_the_true_pose() -> None:
    fw = opened(start_pose=(2.0, -1.0, math.radians(30)))
    fw.feed(P.Vel(250).encode(), 0.0)
    t = 0.0
    for k in range(40):
        t = 0.3 * (k + 1)
        collect(fw, t)
        fw.feed(P.RVel(int(40 * math.sin(0.4 * k))).encode(), t)
    sip = sips_of(collect(fw, t + 0.1))[-1][1]
    x, y, yaw = fw.true_pose()
    c, s = math.cos(-math.radians(30)), math.sin(-math.radians(30))
    dx, dy = x - 2.0, y + 1.0
    ex, ey = (c * dx - s * dy) * 1000, (s * dx + c * dy) * 1000
    assert sip.xpos == round(ex) % 32768 and sip.ypos == round(ey) % 32768
    th = (yaw - math.radians(30)) / (2 * math.pi) * 4096
    assert (sip.thpos - round(th)) % 4096 == 0


def test_p3dx_subtype_counts_in_dist_conv_units() -> None:
    fw = Firmware(builtin_params("p3dx"))
    handshake(fw)
    fw.feed(P.Open().encode() + P.Enable(1).encode() + P.Vel(200).encode(), 0.0)
    sip = sips_of(collect(fw, 3.0, every=[P.Pulse().encode()]))[-1][1]
    assert sip.xpos == round(fw.odometry()[0] * 1000 / 0.485)


def test_flags_sonar_and_battery() -> None:
    fw = opened(enable=False)
    sip = sips_of(collect(fw, 0.5))[-1][1]
    assert sip.flags & 1 == 0 and sip.flags & 0b110 == 0b110  # sonar on from OPEN
    assert sip.battery == 130 and sip.battery_x10 == 130
    # One sonar per array every 40 ms: 5 readings per 100 ms on average, all max range.
    readings = [r for _, s in sips_of(collect(fw, 2.5)) for r in s.sonar]
    assert len(readings) == pytest.approx(2 * 2.0 / 0.04, abs=4)
    assert {n for n, _ in readings} == set(range(16))
    assert {r for _, r in readings} == {5000}
    fw.feed(P.Sonar(0).encode() + P.Enable(1).encode() + P.DigOut(0x0F, 0x05).encode(), 2.5)
    sip = sips_of(collect(fw, 2.7))[-1][1]
    assert sip.sonar == () and sip.flags & 0b111 == 1 and sip.digout == 0x05
    assert (sip.grip_state, sip.charge_state, sip.fault_flags) == (0, 0, 0)


def test_battery_drains_with_use() -> None:
    fw = opened()
    fw.feed(P.SetA(2000).encode() + P.Vel(1200).encode(), 0.0)
    collect(fw, 600.0, every=[P.Pulse().encode()])
    assert 12.0 < fw.battery_v < 12.85


def test_sonar_ranges_against_a_wall() -> None:
    # A wall 2 m ahead, across the robot's path; the robot at the origin facing it.
    fw = opened(walls=[(2.0, -5.0, 2.0, 5.0)])
    got = {n: r for _, s in sips_of(collect(fw, 1.0)) for n, r in s.sonar}
    assert set(got) == set(range(16))
    for n, (sx, _sy, sth) in enumerate(PRM.sonar_poses):
        lo = sth - math.radians(15)
        hi = sth + math.radians(15)
        # nearest wall point inside the cone: straight ahead if the cone holds 0°, else along
        # the cone edge nearest to 0°
        if lo <= 0.0 <= hi:
            expect = 2.0 - sx
        elif abs(lo) < math.pi / 2 or abs(hi) < math.pi / 2:
            edge = lo if abs(lo) < abs(hi) else hi
            expect = (2.0 - sx) / math.cos(edge) if math.cos(edge) > 0 else math.inf
        else:
            expect = math.inf
        want = 5000 if expect > 5.0 else round(expect * 1000)
        assert got[n] == want, (n, got[n], want)
    assert got[3] == got[4] == 1834


def test_beam_range_geometry() -> None:
    wall = [(1.0, -1.0, 1.0, 1.0)]
    assert beam_range(0.0, 0.0, 0.0, wall) == pytest.approx(1.0)
    assert beam_range(0.0, 0.0, math.radians(40), wall) == pytest.approx(1 / math.cos(
        math.radians(25)))
    assert beam_range(0.0, 0.0, math.pi, wall) == math.inf
    # the segment's end inside the cone
    assert beam_range(0.0, 0.0, 0.0, [(1.0, 0.1, 1.0, 3.0)]) == pytest.approx(math.hypot(1, 0.1))


def test_stall_and_bumpers_at_a_wall() -> None:
    fw = opened(walls=[(1.0, -5.0, 1.0, 5.0)])
    fw.feed(P.Vel(300).encode(), 0.0)
    sips = [s for _, s in sips_of(collect(fw, 6.0, every=[P.Pulse().encode()]))]
    x = fw.true_pose()[0]
    assert x == pytest.approx(1.0 - PRM.radius_m, abs=0.02)  # stopped by the wall
    last = sips[-1]
    assert last.stall_bumpers & 0x101 == 0x101
    assert last.stall_bumpers & 0xFE00 == 1 << (9 + 2)  # front, middle segment
    assert last.stall_bumpers & 0x00FE == 0
    assert fw.stats.stall_steps > 0
    # Backing off works (once the pushing setpoint has ramped down) and clears the stall.
    fw.feed(P.Vel(-200).encode(), 6.0)
    sips = [s for _, s in sips_of(collect(fw, 9.0, every=[P.Pulse().encode()]))]
    assert sips[-1].stall_bumpers == 0 and fw.true_pose()[0] < x - 0.1


# --- streams, simulator commands, baud ------------------------------------------------


def test_encoder_stream() -> None:
    fw = opened()
    fw.feed(P.EncoderRequest(2).encode() + P.Vel(200).encode() + P.RVel(20).encode(), 0.0)
    pk = [p for _, p in collect(fw, 3.0, every=[P.Pulse().encode()])]
    enc = [p for p in pk if isinstance(p, P.EncoderPacket)]
    assert len(enc) == len([p for p in pk if isinstance(p, P.Sip)]) == 30
    d, psi = fw._plant.d, fw._plant.psi
    half = 1.0 / 0.0056 / 1000.0
    assert enc[-1].left == pytest.approx((d - half * psi) * 128000, abs=1)
    assert enc[-1].right == pytest.approx((d + half * psi) * 128000, abs=1)
    fw.feed(P.EncoderRequest(0).encode(), 3.0)
    assert not [p for _, p in collect(fw, 3.5) if isinstance(p, P.EncoderPacket)]


def test_sim_set_pose_reset_and_stat() -> None:
    fw = opened(start_pose=(1.0, 2.0, 0.0))
    fw.feed(P.Vel(300).encode(), 0.0)
    collect(fw, 2.0, every=[P.Pulse().encode()])
    odo = fw.odometry()
    fw.feed(P.SimSetPose(-3000, 500, 90).encode(), 2.0)
    assert fw.true_pose() == pytest.approx((-3.0, 0.5, math.pi / 2))
    assert fw.odometry() == pytest.approx(odo)
    st_pkt = P.decode_packet(fw.feed(P.SimStatRequest(1).encode(), 2.0))
    assert isinstance(st_pkt, P.SimStat)
    assert (st_pkt.true_x, st_pkt.true_y, st_pkt.true_th) == (-3000, 500, 90)
    fw.feed(P.SimStatRequest(2).encode(), 2.0)
    stats = [p for _, p in collect(fw, 2.5) if isinstance(p, P.SimStat)]
    assert len(stats) == 5 and stats[-1].true_y > 500  # moving along +y now
    fw.feed(P.SimReset().encode(), 2.5)
    assert fw.true_pose() == pytest.approx((1.0, 2.0, 0.0))
    assert fw.odometry() == pytest.approx((0.0, 0.0, 0.0))
    assert fw.true_state()[3:] == (0.0, 0.0)


def test_hostbaud_switches_at_once() -> None:
    fw = opened(link="serial")
    for code, baud in enumerate((9600, 19200, 38400, 57600, 115200)):
        fw.feed(P.HostBaud(code).encode(), 0.0)
        assert fw.host_baud == baud
    cfg = P.decode_packet(fw.feed(P.ConfigRequest(1).encode(), 0.0))
    assert cfg.host_baud == 4


# --- plant faults ---------------------------------------------------------------------


def drive_straight(**kw: object) -> Firmware:
    fw = opened(**kw)
    fw.feed(P.Vel(400).encode(), 0.0)
    collect(fw, 10.0, every=[P.Pulse().encode()])
    return fw


def test_slip_moves_the_truth_less_than_odometry() -> None:
    fw = drive_straight(slip=0.1)
    odo_x, truth_x = fw.odometry()[0], fw.true_pose()[0]
    assert truth_x == pytest.approx(0.9 * odo_x, rel=1e-6)


def test_delta_of_eq1_drifts_the_truth() -> None:
    fw = drive_straight(delta=(0.0, 0.01, 0.0, 0.0))
    assert fw.true_pose()[1] == pytest.approx(0.1, abs=1e-9)
    assert fw.odometry()[1] == pytest.approx(0.0, abs=1e-9)


def test_odometry_noise_and_velocity_noise() -> None:
    clean = drive_straight()
    noisy = drive_straight(odom_noise=0.02, velocity_noise_mps=0.01, seed=3)
    assert noisy.true_pose() == pytest.approx(clean.true_pose(), abs=1e-12)
    err = math.dist(noisy.odometry()[:2], clean.odometry()[:2])
    assert 0.002 < err < 0.3
    sips = [s for _, s in sips_of(collect(noisy, 12.0, every=[P.Pulse().encode()]))]
    assert len({s.l_vel - s.r_vel for s in sips}) > 3  # the two wheels disagree at random


def test_sip_pause() -> None:
    fw = opened(sip_pause=(1.0, 0.5))
    times = [round(t, 3) for t, _ in sips_of(collect(fw, 2.0))]
    assert all(not 1.0 <= t < 1.5 for t in times) and 1.5 in times and 0.9 in times
    assert fw.stats.sips_paused == 5
