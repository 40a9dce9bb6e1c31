"""Fleet safety (issue 9): every message decode error is a MessageError (counted, dropped);
an e-stop or a stop wins over a start received before it, whatever is in flight."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
from fleet_helpers import MISSION, PARAMS, TEXT, control, make_daemon, sip
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx import fleet as FL
from p3dx.control.mission import MissionError
from p3dx.paths import fixture

NOW = 1.7e9

# ---------------------------------------------------------------------------------------------
# 9.5: a message's numbers cannot crash the decoder

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.integers(-10**400, 10**400)
    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                               max_size=4),
    max_leaves=12)

_SKELETONS = [json.loads(FL.encode(m)) for m in (
    FL.StateMsg("r1", NOW, 1, NOW - 0.01, (1.0, 2.0, 0.5, 0.3, 0.1), 0.2, "track",
                mission="m", k=3, t_s=0.3, err_m=0.01, battery_v=13.0),
    FL.EventMsg("r1", NOW, 1, "info", "x", "start:cli:1"),
    FL.StartMsg("cli", NOW, 1, "m-1", NOW + 2, "name: x"),
    FL.StopMsg("cli", NOW, 1, "m-1", "why"),
    FL.EStopMsg("cli", NOW, 1, "why"),
    FL.FormationMsg("cli", NOW, 1, "m-1", 3.0, {"column": {"spacing_m": 1.0}}, 2.0),
)]


@st.composite
def near_messages(draw: st.DrawFn) -> dict[str, object]:
    """A valid message with some fields (or list items) replaced by arbitrary JSON: the
    decoder's every field check is reached with values of every type and size."""
    obj = dict(draw(st.sampled_from(_SKELETONS)))
    keys = sorted(obj)
    for key in draw(st.lists(st.sampled_from(keys), min_size=1, max_size=3)):
        value = obj[key]
        if isinstance(value, list) and value and draw(st.booleans()):
            value = list(value)
            value[draw(st.integers(0, len(value) - 1))] = draw(json_values)
            obj[key] = value
        else:
            obj[key] = draw(json_values)
    return obj


def _decode_or_message_error(payload: bytes) -> None:
    try:
        FL.decode(payload)
    except FL.MessageError:
        pass


@settings(max_examples=150)
@given(near_messages())
def test_no_field_value_raises_anything_but_a_message_error(obj: dict[str, object]) -> None:
    _decode_or_message_error(json.dumps(obj).encode())


@settings(max_examples=80)
@given(json_values)
def test_arbitrary_json_raises_nothing_but_a_message_error(value: object) -> None:
    _decode_or_message_error(json.dumps(value).encode())


def test_a_400_digit_number_is_a_range_error_counted_by_the_daemon() -> None:
    big = 10**400
    for skeleton, key in ((_SKELETONS[4], "t"), (_SKELETONS[0], "t_sip"),
                          (_SKELETONS[0], "battery_v"), (_SKELETONS[2], "start_t")):
        obj = dict(skeleton, **{key: big})
        try:
            FL.decode(json.dumps(obj).encode())
        except FL.MessageError as err:
            assert err.reason == "range" and key in err.text
        else:
            raise AssertionError(f"{key}: a 400-digit number accepted")
    obj = dict(_SKELETONS[0], state=[big, 0, 0, 0, 0])
    d, fake, bus = make_daemon("r2")
    try:
        d.on_control(json.dumps(dict(_SKELETONS[4], t=big)).encode(), "p3dx/f/mission",
                     time.time())
        assert d.counters.snapshot()["rejected"] == {"range": 1}
        assert not fake.commands()
        try:
            FL.decode(json.dumps(obj).encode())
        except FL.MessageError as err:
            assert err.reason == "range"
    finally:
        d.close()


# ---------------------------------------------------------------------------------------------
# 9.1: an e-stop (or a stop) received during a start's build wins


class _SlowBuild:
    """FormationRole whose construction waits until released: the daemon's worker is in the
    middle of building a started mission when the next message arrives."""

    def __init__(self, real: type) -> None:
        self.real = real
        self.entered = threading.Event()
        self.release = threading.Event()

    def __call__(self, *args: object, **kwargs: object) -> object:
        self.entered.set()
        assert self.release.wait(5.0)
        return self.real(*args, **kwargs)


def _start_during(monkeypatch, robot: str, interrupt: FL.Message):
    """Start mission m-1 at once, and deliver ``interrupt`` while its role is being built."""
    slow = _SlowBuild(FL.FormationRole)
    monkeypatch.setattr(FL, "FormationRole", slow)
    d, fake, bus = make_daemon(robot)
    now = time.time()
    sip(d, now - 0.05, *MISSION.robots[0].start)
    d.on_control(FL.encode(FL.StartMsg("cli", now, 1, "m-1", now + 0.01, TEXT)),
                 "p3dx/f/mission", time.time())
    assert slow.entered.wait(5.0)
    d.on_control(FL.encode(interrupt), "p3dx/f/mission", time.time())
    slow.release.set()
    d.drain()
    monkeypatch.setattr(FL, "FormationRole", slow.real)
    for k in range(4):
        sip(d, now + 0.05 + k * 0.1, *MISSION.robots[0].start)
    return d, fake, bus, now


def test_an_estop_during_a_starts_build_is_not_undone(monkeypatch) -> None:
    d, fake, bus, now = _start_during(monkeypatch, "r1",
                                      FL.EStopMsg("op", time.time(), 7, id="estop-op-1"))
    try:
        assert d.estopped and d.role is None and bus.states()[-1].mode == "estop"
        # nothing after the E_STOP, and no motor enable either
        after = fake.calls[fake.calls.index(("e_stop",)) + 1:]
        assert not [c for c in after if c[0] in ("vel", "enable")], after
        assert any("e-stop" in e.text and e.ref == "start:cli:1" for e in bus.events()
                   if e.level == "error"), [e.text for e in bus.events()]
        # The start re-sent (the CLI repeats it until answered) is the same, earlier, start.
        control(d, FL.StartMsg("cli", now, 1, "m-1", now + 0.01, TEXT))
        sip(d, time.time() + 0.05, *MISSION.robots[0].start)
        assert d.estopped and fake.commands()[-1] == ("e_stop",)
        # A new start that does not name the e-stop is refused; one that names it clears it.
        t = time.time()
        control(d, FL.StartMsg("cli", t, 8, "m-2", t + 0.01, TEXT))
        assert d.estopped and "e-stop estop-op-1 is latched" in bus.events()[-1].text
        control(d, FL.StartMsg("cli", t, 9, "m-3", t + 0.01, TEXT, clears=("estop-op-1",)))
        sip(d, t + 0.1, *MISSION.robots[0].start)
        assert not d.estopped and fake.commands()[-1][0] == "vel"
    finally:
        d.close()


def test_a_stop_during_a_starts_build_cancels_it(monkeypatch) -> None:
    for stop in (FL.StopMsg("op", time.time(), 7), FL.StopMsg("op", time.time(), 7, "m-1")):
        d, fake, bus, now = _start_during(monkeypatch, "r1", stop)
        try:
            assert d.role is None and bus.states()[-1].mode == "stopped", bus.states()[-1]
            assert not [c for c in fake.commands() if c[0] == "vel"]
        finally:
            d.close()
    # A stop for another mission does not cancel this one.
    d, fake, bus, now = _start_during(monkeypatch, "r1", FL.StopMsg("op", time.time(), 7, "x"))
    try:
        assert d.role is not None and fake.commands()[-1][0] == "vel"
    finally:
        d.close()


# ---------------------------------------------------------------------------------------------
# 9.2 (daemon side): one controller per mission, built off the control path, bounded


def test_a_role_builds_its_controller_once_and_a_tiny_t0_is_refused(monkeypatch) -> None:
    import tracemalloc

    import yaml

    from p3dx.control import mission as CM
    from p3dx.fleet import role as R

    built: list[object] = []

    class Counting(CM.MissionController):
        def __init__(self, *args: object, **kwargs: object) -> None:
            built.append(self)
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(R, "MissionController", Counting)
    data = yaml.safe_load(TEXT)
    data["duration_s"] = 3600
    text = yaml.safe_dump(data)
    mission = FL.mission_from_text(text, "test", max_duration_s=3600)
    tracemalloc.start()
    role = FL.FormationRole(mission, 1, start_t=NOW, phase_s=0.0, theta=PARAMS.theta,
                            a=PARAMS.a_m, v_max=1.2, w_max=5.0, accel=(2.0, 5.2))
    held, _peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert len(built) == 1
    assert held < 1e6, held  # the README states what a 3600 s mission holds
    own = np.array([*MISSION.robots[1].start, 0.0, 0.0])
    lead = np.array([*MISSION.robots[0].start, 0.0, 0.0])
    aligned = FL.Aligned(tuple(lead), 0.0, FL.LeaderSample(NOW, tuple(lead), 0.2, NOW, NOW))
    role.step(NOW, own, aligned)
    role.step(NOW + 0.1, own, None)  # leader lost, then back: reset, not rebuilt
    role.step(NOW + 0.2, own, aligned)
    assert len(built) == 1
    # A start asking for more samples than the daemon's budget is refused before any build.
    data["t0_s"] = 0.001
    started = time.perf_counter()
    try:
        FL.mission_from_text(yaml.safe_dump(data), "test", max_duration_s=3600)
    except MissionError as exc:
        assert "t0_s" in str(exc)
    else:
        raise AssertionError("3.6 million samples accepted")
    assert time.perf_counter() - started < 1.0 and len(built) == 1


# ---------------------------------------------------------------------------------------------
# 9.3: a leader whose robot link dropped says so; its followers stop on it


def test_a_leader_whose_link_was_severed_stops_its_followers(tmp_path) -> None:
    import dataclasses
    import math

    from p3dx.emulator import RobotSpec, Server, World
    from p3dx.emulator.faults import Faults
    from p3dx.fleet.daemon import Daemon
    from p3dx.mission.runner import axle_start
    from p3dx.tools.bench_fleet import free_ports, mission_text

    mission = dataclasses.replace(MISSION, robots=MISSION.robots[:2])
    poses = [axle_start(r.start, PARAMS.a_m) for r in mission.robots]
    world = World([RobotSpec(name="r1", pose=poses[0],
                             faults=Faults(sever_at_s=4.0, sever_for_s=1.2)),
                   RobotSpec(name="r2", pose=poses[1])])
    server = Server(world, tcp_base=0)
    t_sever = time.monotonic() + 4.0 - server.now()  # the emulator's times are its own
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    zports = free_ports(3)
    eps = [f"tcp/127.0.0.1:{p}" for p in zports]
    daemons: list[Daemon] = []
    seen: dict[str, list[FL.StateMsg]] = {"r1": [], "r2": []}
    observer = None
    try:
        for i, name in enumerate(("r1", "r2")):
            x, y, yaw = poses[i]
            cfg = FL.parse_daemon_config({
                "fleet": "sever", "robot": name,
                "url": f"socket://127.0.0.1:{server.endpoints[i].tcp[1]}",
                "pose": {"x_m": x, "y_m": y, "yaw_deg": math.degrees(yaw)},
                "zenoh": {"listen": [eps[i]], "connect": eps[:i]}})
            d = Daemon(cfg)
            d.start()
            daemons.append(d)
        observer = FL.Bus("sever", FL.BusConfig((eps[2],), tuple(eps[:2])))
        observer.subscribe("p3dx/sever/*/state",
                           lambda p, k, t: seen[FL.robot_of_key(k)].append(FL.decode(p)))
        import yaml

        data = yaml.safe_load(mission_text(Path(fixture("missions", "exp-line.yaml")), 12.0))
        data["robots"] = data["robots"][:2]
        data["formation"][0]["shape"] = {"column": {"spacing_m": 1.0}}
        now = time.time()
        start = FL.StartMsg("cli", now, 1, "sev-1", now + 0.5, yaml.safe_dump(data))
        deadline = time.monotonic() + 5.0
        while not all(s and s[-1].mission == "sev-1" for s in seen.values()):
            observer.publish(FL.mission_key("sever"), FL.encode(start))
            time.sleep(0.1)
            assert time.monotonic() < deadline, "the daemons never took the mission"
        while time.monotonic() < t_sever + 3.0:
            time.sleep(0.1)
        wall_sever = time.time() - (time.monotonic() - t_sever)
        before = [s.mode for s in seen["r1"] if s.t < wall_sever]
        assert "track" in before, ("the mission did not run before the sever", before)
        after = [s for s in seen["r1"] if s.t >= wall_sever]
        # The leader never reports track again: lost (at the Lost event, 0.75 s in), then
        # stopped with the reason once the link is back (its motors are off).
        assert "track" not in {s.mode for s in after}, [s.mode for s in after]
        assert after and after[-1].mode == "stopped", [s.mode for s in after]
        assert "link lost" in (after[-1].error or ""), after[-1].error
        assert any(s.mode == "lost" for s in after)
        # The follower stopped on it and stays stopped: zero commands, at rest (its part
        # ended after LEADER_GONE_S).
        t_lost = next(s.t for s in after if s.mode in ("lost", "stopped"))
        follower = [s for s in seen["r2"] if s.t > t_lost + 0.3]
        assert follower and {s.mode for s in follower} <= {"leader-lost", "stopped"}, \
            {s.mode for s in follower}
        assert follower[-1].mode == "stopped" and "no usable state" in follower[-1].error
        assert all(s.cmd == (0.0, 0.0) for s in follower)
        assert abs(world.true_states()[1][3]) < 0.02
    finally:
        if observer is not None:
            observer.close()
        for d in daemons:
            d.close()
        server.stop()
        thread.join(2.0)
        server.close()
