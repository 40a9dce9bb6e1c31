"""Serial lines as they are: bytes paced at the baud (8N1), a USB adapter's latency timer, and
the emulated robots that sit behind them, in lock-step and on real pseudo-terminals."""

from __future__ import annotations

import math
import os
import select
import termios
import threading
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from p3dx import protocol as P
from p3dx.emulator import Faults, RobotSpec, Server, World
from p3dx.emulator.pacing import FTDI_PAYLOAD_BYTES, FrameCutter, Pipe, UsbTimer, wire_time

BT_9600 = 10 / 9600  # one byte at 9600 baud, 8N1


def test_wire_time_is_ten_bits_a_byte() -> None:
    # The figures: a 50-byte SIP takes 52 ms at 9600, 13 ms at 38400.
    assert wire_time(50, 9600) == pytest.approx(0.0521, abs=1e-4)
    assert wire_time(50, 38400) == pytest.approx(0.0130, abs=1e-4)


def test_each_frame_of_a_write_arrives_with_its_last_byte() -> None:
    pipe = Pipe()
    vel, rvel = P.Vel(300).encode(), P.RVel(20).encode()
    last = pipe.send(vel + rvel, 1.0, baud=9600, pace=9600)
    assert last == pytest.approx(1.0 + 18 * BT_9600)
    assert pipe.receive(1.0 + 9 * BT_9600 - 1e-6) == b""
    assert pipe.receive(1.0 + 9 * BT_9600) == vel  # VEL acts before RVEL has arrived
    assert pipe.receive(1.0 + 18 * BT_9600 - 1e-6) == b""
    assert pipe.receive(1.0 + 18 * BT_9600) == rvel


def test_a_write_waits_for_the_line() -> None:
    pipe = Pipe()
    a = P.Sync(0).encode()
    pipe.send(a, 0.0, pace=9600)
    assert pipe.send(a, 0.001, pace=9600) == pytest.approx(12 * BT_9600)  # queued behind


frames = st.lists(st.binary(min_size=1, max_size=40).map(P.make_frame), min_size=1,
                  max_size=12)


@given(frames, st.lists(st.integers(0, 600), max_size=12),
       st.lists(st.floats(0.0, 0.05), min_size=13, max_size=13),
       st.sampled_from([9600, 19200, 38400, 115200]))
def test_paced_stream_keeps_bytes_and_times_every_frame(
        chunks: list[bytes], cuts: list[int], gaps: list[float], baud: int) -> None:
    # Any stream of frames, written in any pieces at any moments: the bytes come out whole and
    # in order, and every frame is delivered exactly when its last byte has crossed the line.
    stream = b"".join(chunks)
    bounds = sorted({min(c, len(stream)) for c in cuts} | {0, len(stream)})
    writes = [stream[a:b] for a, b in zip(bounds, bounds[1:], strict=False)]
    pipe = Pipe()
    t, free = 0.0, 0.0
    byte_end: list[float] = []  # when each byte of the stream has arrived
    for w, gap in zip(writes, gaps, strict=False):
        t += gap
        start = max(t, free)
        byte_end += [start + (k + 1) * 10 / baud for k in range(len(w))]
        free = start + len(w) * 10 / baud
        pipe.send(w, t, baud=baud, pace=baud)
    got = bytearray()
    times = []
    while (piece := pipe.pop_due(math.inf)) is not None:
        got += piece.data
        times.append(piece.t)
    assert bytes(got) == stream
    assert times == sorted(times)
    for end in np.cumsum([len(c) for c in chunks]):
        assert min(abs(x - byte_end[end - 1]) for x in times) < 1e-9


@given(frames, st.lists(st.integers(1, 30), min_size=1, max_size=30))
def test_frame_cutter_finds_frame_ends_across_any_split(chunks: list[bytes],
                                                        sizes: list[int]) -> None:
    stream = b"".join(chunks)
    cutter = FrameCutter()
    found, pos = [], 0
    while pos < len(stream):
        size = sizes[len(found) % len(sizes)] if sizes else len(stream)
        part = stream[pos:pos + size]
        found += [pos + c for c in cutter.cuts(part)]
        pos += len(part)
    assert found == list(np.cumsum([len(c) for c in chunks]))


def test_usb_timer_holds_bytes_until_it_expires() -> None:
    timer = UsbTimer(0.016, phase=0.0)  # expiries at 16, 32, 48 … ms
    out, _ = timer.release(np.array([0.001, 0.010, 0.017]))
    assert out.tolist() == pytest.approx([0.016, 0.016, 0.032])


def test_usb_timer_sends_a_full_packet_at_once_and_restarts() -> None:
    timer = UsbTimer(0.016, phase=0.0)
    arrivals = np.arange(1, 70) * 1e-4  # 69 bytes in 6.9 ms
    out, _ = timer.release(arrivals)
    full = arrivals[FTDI_PAYLOAD_BYTES - 1]
    assert (out[:FTDI_PAYLOAD_BYTES] == full).all()  # the 62nd byte takes the packet
    assert (out[FTDI_PAYLOAD_BYTES:] == pytest.approx(full + 0.016))  # timer restarted
    assert timer.fills == 1


def test_a_sip_through_a_16_ms_adapter_waits_for_the_timer() -> None:
    pipe = Pipe(usb_latency_s=0.016)
    assert pipe.usb is not None
    sip_end = 0.5 + wire_time(50, 38400)
    pipe.send(bytes(50), 0.5, baud=38400, pace=38400)
    tick = pipe.usb.tick
    assert sip_end <= tick < sip_end + 0.016 + 1e-9
    assert pipe.next_delivery() == pytest.approx(tick)


def test_faults_take_usb_latency_for_both_or_each_direction() -> None:
    assert Faults(usb_latency_ms=16).usb_latency_s == (0.016, 0.016)
    assert Faults.from_mapping({"usb_latency_ms": [16, 1]}).usb_latency_s == (0.016, 0.001)
    from p3dx.emulator import WorldError

    with pytest.raises(WorldError, match="usb_latency_ms"):
        Faults.from_mapping({"usb_latency_ms": -1})


# --- the World: wire times in lock-step -------------------------------------------------


def _serial_world(**faults: object) -> World:
    world = World([RobotSpec(link="serial", faults=Faults(**faults))])  # type: ignore[arg-type]
    world.set_client_baud(0, 9600)
    return world


def test_lockstep_sync_round_trip_takes_both_wire_times() -> None:
    world = _serial_world()
    sync = P.Sync(0).encode()
    assert world.feed(0, sync, 1.0) == b""
    assert world.next_deadline() == pytest.approx(1.0 + 6 * BT_9600)  # SYNC0 arrives
    world.advance(world.next_deadline())
    assert world.next_deadline() == pytest.approx(1.0 + 12 * BT_9600)  # the reply arrives
    assert world.advance(1.0 + 12 * BT_9600 - 1e-6) == [b""]
    assert world.advance(1.0 + 12 * BT_9600) == [sync]


def _open(world: World, t: float = 0.0) -> float:
    for cmd in (P.Sync(0), P.Sync(1), P.Sync(2), P.Open(), P.Enable(1)):
        world.feed(0, cmd.encode(), t)
        t += 0.05
        world.advance(t)
    return t


def test_lockstep_command_acts_when_its_last_byte_arrives() -> None:
    world = _serial_world()
    t = _open(world)
    fw = world.robot(0)
    world.feed(0, P.Vel(300).encode() + P.RVel(20).encode(), t)
    world.advance(t + 9 * BT_9600 - 1e-6)
    assert fw.targets == (0.0, 0.0)
    world.advance(t + 9 * BT_9600)
    assert fw.targets[0] == pytest.approx(0.3) and fw.targets[1] == 0.0
    world.advance(t + 18 * BT_9600)
    assert fw.targets[1] == pytest.approx(math.radians(20))


def test_lockstep_sip_arrives_its_wire_time_after_its_measurement() -> None:
    world = _serial_world()
    t = _open(world)
    world.feed(0, P.Vel(400).encode(), t)
    world.advance(t + 1.0)  # up to speed
    t_sip = world.robot(0).next_deadline()
    while True:
        t = world.next_deadline()
        out = world.advance(t)[0]
        if out and P.Decoder("robot").feed(out) and t > t_sip:
            break
    n = len(out)
    assert n >= 40 and t == pytest.approx(t_sip + wire_time(n, 9600))
    # the truth the metrics use is the robot's when that SIP was measured, not now
    measured = world.measured_states()[0]
    assert measured[:3] == pytest.approx(world.robot(0).true_state(t_sip)[:3], abs=1e-9)
    assert not np.allclose(measured[:2], world.robot(0).true_state(t)[:2], atol=1e-4)


def test_measured_states_match_the_sip_a_late_reader_has() -> None:
    # A mission thread that runs a cycle late must get the truth of the SIP its driver had,
    # not the one delivered since (at 0.3 m/s a cycle is 30 mm of error that is not there).
    world = _serial_world()
    t = _open(world)
    world.feed(0, P.Vel(300).encode(), t)
    world.advance(t + 1.0)
    got = []
    while len(got) < 2:
        t = world.next_deadline()
        out = world.advance(t)[0]
        if out and out[3] in (0x32, 0x33):
            got.append((t, world.measured_states()[0].copy()))
    (t1, s1), (t2, s2) = got
    assert np.allclose(world.measured_states([t1 + 0.01])[0], s1)
    assert np.allclose(world.measured_states([t2])[0], s2)
    assert not np.allclose(s1[:2], s2[:2], atol=0.01)


def test_loop_time_is_the_physical_floor_when_the_client_answers_at_once() -> None:
    world = _serial_world()
    t = _open(world)
    world.loop_times[0].clear()
    sizes = []
    for _ in range(5):  # answer every SIP the moment it has arrived
        while not (out := world.advance(t := world.next_deadline())[0]) or out[3] not in (
                0x32, 0x33):
            pass
        sizes.append(out[2] + 3)  # the SIP frame's length (sonar readings vary it)
        world.feed(0, P.Vel(100).encode() + P.RVel(5).encode(), t)
    loops = list(world.loop_times[0])
    assert len(loops) == 5
    for lt, sip in zip(loops, sizes, strict=True):
        assert lt.latency_s == pytest.approx(lt.floor_s, abs=1e-9)
        assert lt.floor_s == pytest.approx(wire_time(sip + 18, 9600), abs=1e-9)


def test_tcp_links_are_unpaced_unless_asked() -> None:
    sync = P.Sync(0).encode()
    assert World(1).feed(0, sync, 0.0) == sync
    paced = World(1, pace_tcp=9600)
    assert paced.feed(0, sync, 0.0) == b""
    assert paced.next_deadline() == pytest.approx(6 * BT_9600)


# --- real time: a pty paced at the baud the client set ----------------------------------


def _set_baud(fd: int, speed: int) -> None:
    attrs = termios.tcgetattr(fd)
    attrs[4] = attrs[5] = speed
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


def test_pty_round_trip_is_never_faster_than_the_wire(tmp_path) -> None:
    world = World(1)
    with Server(world, tcp_base=None, pty_prefix=str(tmp_path / "r")) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        fd = os.open(server.endpoints[0].pty_link or "", os.O_RDWR | os.O_NOCTTY)
        try:
            import tty

            tty.setraw(fd)
            _set_baud(fd, termios.B9600)
            sync = P.Sync(0).encode()
            trips = []
            for _ in range(5):
                t0 = time.monotonic()
                os.write(fd, sync)
                got = b""
                while len(got) < len(sync):
                    select.select([fd], [], [], 1.0)
                    got += os.read(fd, 64)
                trips.append(time.monotonic() - t0)
                assert got == sync
            floor = 12 * BT_9600  # 6 bytes each way at 9600: 12.5 ms
            assert min(trips) >= floor - 1e-4
            assert sorted(trips)[2] < floor + 0.050  # and not much slower (a loaded machine)
        finally:
            os.close(fd)
            server.stop()
            thread.join(2.0)


def test_driver_asks_for_low_latency_and_info_reports_it(tmp_path, capsys) -> None:
    # A pty has no ASYNC_LOW_LATENCY flag: the driver asks (the ioctl is refused), says why,
    # and connects all the same; a TCP link has no such thing. `p3dx info` reports it.
    import argparse
    import json

    from p3dx.driver import Robot
    from p3dx.tools import info

    world = World(1)
    with Server(world, tcp_base=0, pty_prefix=str(tmp_path / "r")) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        try:
            link = server.endpoints[0].pty_link or ""
            args = argparse.Namespace(url=link, json=True, params=None, baud=None,
                                      timeout=10.0, sips=1)
            assert info.run(args) == 0
            report = json.loads(capsys.readouterr().out)
            assert report["low_latency"] == "not available (Inappropriate ioctl for device)"
            assert report["baud"] == 38400
            host, port = server.endpoints[0].tcp  # type: ignore[misc]
            with Robot.connect(f"socket://{host}:{port}", command_timeout=None) as robot:
                assert robot.low_latency.startswith("n/a")
        finally:
            server.stop()
            thread.join(2.0)
