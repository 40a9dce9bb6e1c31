"""The fleet: messages and their checks, time alignment, staleness, the formation role, the
daemon config, the Zenoh bus, and three daemons as processes end to end."""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from fleet_helpers import TEXT, control, make_daemon, sip
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx import fleet as FL
from p3dx.control import model as M
from p3dx.control.mission import MissionController, MissionError, load_mission
from p3dx.params import builtin_params
from p3dx.paths import fixture

NOW = 1.7e9
FLEET_FIXTURES = sorted(Path(fixture("fleet", "fleet.yaml")).parent.glob("*.yaml"))

# ---------------------------------------------------------------------------------------------
# Messages

names = st.from_regex(r"[A-Za-z0-9_\-]{1,64}", fullmatch=True)
ids = st.from_regex(r"[A-Za-z0-9_\-.:]{1,128}", fullmatch=True)
times = st.floats(1.1e9, 9.9e9)
texts = st.text(max_size=FL.MAX_TEXT)


def _bounded(b: float) -> st.SearchStrategy[float]:
    return st.floats(-b, b, allow_nan=False, allow_infinity=False)


@st.composite
def states(draw: st.DrawFn) -> FL.StateMsg:
    t = draw(times)
    return FL.StateMsg(
        sender=draw(names), t=t, seq=draw(st.integers(0, 2**63)),
        t_sip=t - draw(st.floats(0, 5)),
        state=(draw(_bounded(1e5)), draw(_bounded(1e5)), draw(_bounded(4 * math.pi)),
               draw(_bounded(5.0)), draw(_bounded(20.0))),
        a_m=draw(st.floats(0.0, 2.0)), mode=draw(st.sampled_from(FL.MODES)),
        cmd=(draw(_bounded(5.0)), draw(_bounded(20.0))),
        mission=draw(st.none() | ids), k=draw(st.none() | st.integers(-(2**31), 2**31)),
        t_s=draw(st.none() | _bounded(1e6)), err_m=draw(st.none() | st.floats(0, 1e3)),
        rejected=draw(st.integers(0, 10**9)), error=draw(st.none() | texts),
        battery_v=draw(st.none() | st.floats(0, 100)),
        robots=draw(st.none() | st.lists(names, max_size=FL.MAX_MISSION_ROBOTS).map(tuple)))


shapes = st.dictionaries(names, st.dictionaries(names, st.floats(-1e3, 1e3)), max_size=3)
messages = st.one_of(
    states(),
    st.builds(FL.EventMsg, names, times, st.integers(0, 10**6),
              st.sampled_from(["info", "warning", "error"]), texts,
              st.none() | st.text(max_size=200)),
    st.builds(FL.StartMsg, names, times, st.integers(0, 10**6), ids, times,
              st.text(max_size=2000), st.text(max_size=256)),
    st.builds(FL.StopMsg, names, times, st.integers(0, 10**6), st.none() | ids, texts),
    st.builds(FL.EStopMsg, names, times, st.integers(0, 10**6), texts),
    st.builds(FL.FormationMsg, names, times, st.integers(0, 10**6), ids,
              st.floats(0, 1e6), shapes, st.floats(0, 600)),
)


@settings(max_examples=300, deadline=None)
@given(messages)
def test_every_message_survives_encode_and_decode(msg: FL.Message) -> None:
    payload = FL.encode(msg)
    assert json.loads(payload)["v"] == FL.VERSION
    assert FL.decode(payload) == msg


def _state(**changes: object) -> dict[str, object]:
    obj = json.loads(FL.encode(FL.StateMsg("r1", NOW, 1, NOW - 0.01, (1.0, 2.0, 0.5, 0.3, 0.1),
                                           0.2, "track")))
    obj.update(changes)
    return obj


def _reason(obj: object) -> str:
    raw = obj if isinstance(obj, bytes) else json.dumps(obj).encode()
    with pytest.raises(FL.MessageError) as info:
        FL.decode(raw)
    return info.value.reason


@pytest.mark.parametrize("payload, reason", [
    (b"\xff\xfe\x00garbage", "malformed"),
    (b"{not json", "malformed"),
    (b"[1, 2, 3]", "malformed"),
    (b'{"v": 1, "type": "estop", "sender": "x", "t": NaN, "seq": 1}', "malformed"),
    (b'{"v": 1, "type": "estop", "sender": "x", "t": Infinity, "seq": 1}', "malformed"),
    (b"[" * 5000 + b"]" * 5000, "malformed"),
    (b" " * (FL.MAX_CONTROL_BYTES + 1), "malformed"),
])
def test_bytes_that_are_not_messages_are_rejected(payload: bytes, reason: str) -> None:
    assert _reason(payload) == reason


@pytest.mark.parametrize("changes, reason", [
    ({"v": 1}, "version"),
    ({"v": "1"}, "version"),
    ({"type": "teleport"}, "schema"),
    ({"sender": "r 1"}, "schema"),
    ({"sender": "x" * 65}, "range"),
    ({"t": "now"}, "schema"),
    ({"t": True}, "schema"),
    ({"t": 12.0}, "range"),
    ({"state": [1.0, 2.0, 0.5, 0.3]}, "schema"),
    ({"state": [1.0, 2.0, 0.5, 0.3, "w"]}, "schema"),
    ({"state": [1e9, 2.0, 0.5, 0.3, 0.1]}, "range"),
    ({"state": [1.0, 2.0, 0.5, 50.0, 0.1]}, "range"),
    ({"state": [1.0, 2.0, 0.5, 0.3, math.inf]}, "malformed"),  # json writes Infinity
    ({"cmd": [9.0, 0.0]}, "range"),
    ({"mode": "flying"}, "schema"),
    ({"a_m": -0.2}, "range"),
    ({"seq": -1}, "range"),
    ({"rejected": 1.5}, "schema"),
    ({"error": "x" * (FL.MAX_TEXT + 1)}, "range"),
    ({"t_sip": NOW + 5.0}, "range"),
    ({"extra": 1}, "schema"),
    ({"robots": "r1"}, "schema"),
    ({"robots": ["r1", "r 2"]}, "schema"),
    ({"robots": ["r1"] * (FL.MAX_MISSION_ROBOTS + 1)}, "range"),
])
def test_states_out_of_schema_or_range_are_rejected(changes: dict[str, object],
                                                     reason: str) -> None:
    assert _reason(_state(**changes)) == reason


def test_missing_fields_are_named() -> None:
    obj = _state()
    del obj["t_sip"]
    with pytest.raises(FL.MessageError, match="t_sip"):
        FL.decode(json.dumps(obj).encode())


def test_a_mission_longer_than_allowed_is_rejected_as_a_message() -> None:
    msg = FL.StartMsg("cli", NOW, 1, "m-1", NOW + 2, "x" * (FL.MAX_MISSION_YAML + 1))
    assert _reason(json.loads(FL.encode(msg))) == "range"


def test_clock_checks() -> None:
    start = FL.StartMsg("cli", NOW, 1, "m-1", NOW + 2, "name: x")
    FL.check_fresh(start, NOW + 0.5)
    with pytest.raises(FL.MessageError, match="future") as info:
        FL.check_fresh(start, NOW - 2.0)
    assert info.value.reason == "clock"
    with pytest.raises(FL.MessageError, match="old"):
        FL.check_fresh(start, NOW + 60.0)
    # A late e-stop is still an e-stop.
    FL.check_fresh(FL.EStopMsg("cli", NOW, 1), NOW + 3600.0)


def test_counters_count_by_reason() -> None:
    c = FL.Counters()
    for payload in (b"junk", b"[]", json.dumps(_state(v=7)).encode()):
        try:
            FL.decode(payload)
        except FL.MessageError as err:
            c.reject(err)
    c.reject("mission", "bad mission")
    assert c.total_rejected == 4
    assert c.snapshot()["rejected"] == {"malformed": 2, "version": 1, "mission": 1}
    assert c.last_error is not None and "bad mission" in c.last_error


# ---------------------------------------------------------------------------------------------
# Time alignment

finite = st.floats(-50, 50, allow_nan=False)
velocities = st.tuples(st.floats(-1.5, 1.5), st.floats(-5.0, 5.0))


@settings(max_examples=300, deadline=None)
@given(finite, finite, st.floats(-math.pi, math.pi), velocities, st.floats(-2, 2),
       st.floats(0.05, 0.5))
def test_extrapolation_is_inverted_by_extrapolating_back(x: float, y: float, psi: float,
                                                         vel: tuple[float, float], dt: float,
                                                         a: float) -> None:
    s = (x, y, psi, *vel)
    back = FL.extrapolate(FL.extrapolate(s, dt, a), -dt, a)
    assert np.allclose(back[:2], s[:2], atol=1e-9)
    assert abs(math.remainder(back[2] - psi, 2 * math.pi)) < 1e-9


@settings(max_examples=200, deadline=None)
@given(finite, finite, st.floats(-math.pi, math.pi), velocities, st.floats(0, 1),
       st.floats(0, 1))
def test_extrapolation_composes(x: float, y: float, psi: float, vel: tuple[float, float],
                                dt1: float, dt2: float) -> None:
    s = (x, y, psi, *vel)
    a = 0.2
    once = FL.extrapolate(s, dt1 + dt2, a)
    twice = FL.extrapolate(FL.extrapolate(s, dt1, a), dt2, a)
    assert np.allclose(once[:2], twice[:2], atol=1e-9)
    assert abs(math.remainder(once[2] - twice[2], 2 * math.pi)) < 1e-9


def test_extrapolation_follows_the_unicycle() -> None:
    a = 0.2
    # Straight: the offset point moves u*dt along the heading.
    s = FL.extrapolate((1.0, 2.0, math.pi / 2, 0.3, 0.0), 0.1, a)
    assert np.allclose(s, (1.0, 2.03, math.pi / 2, 0.3, 0.0))
    # Turning: the axle centre stays on the circle of radius u/w around its centre of turn,
    # the offset point a ahead of it.
    u, w = 0.3, 0.5
    start = (0.0 + a, 0.0, 0.0, u, w)  # axle at the origin, heading +x: centre (0, u/w)
    for dt in (0.05, 0.3, 2.0):
        x, y, psi, _, _ = FL.extrapolate(start, dt, a)
        xa, ya = x - a * math.cos(psi), y - a * math.sin(psi)
        assert math.isclose(math.hypot(xa, ya - u / w), u / w, rel_tol=1e-12)
        assert math.isclose(psi, w * dt)
    # Turning in place: the offset point swings on the circle of radius a.
    x, y, psi, _, _ = FL.extrapolate((a, 0.0, 0.0, 0.0, 1.0), math.pi / 2, a)
    assert np.allclose((x, y, psi), (0.0, a, math.pi / 2))


def _sample(t_sip: float, x: float = 0.0) -> FL.LeaderSample:
    return FL.LeaderSample(t_sip, (x, 0.0, 0.0, 0.3, 0.0), 0.2, t_sip + 0.001, t_sip + 0.002)


def test_the_leader_tracker_aligns_and_goes_stale_after_three_cycles() -> None:
    tr = FL.LeaderTracker(0.3)
    assert tr.aligned(NOW) is None  # nothing yet
    assert tr.update(_sample(NOW))
    got = tr.aligned(NOW + 0.05)
    assert got is not None and math.isclose(got.age_s, 0.05, abs_tol=1e-6)
    assert math.isclose(got.state[0], 0.3 * 0.05, abs_tol=1e-6)  # at the follower SIP
    assert tr.aligned(NOW + 0.29) is not None
    assert tr.aligned(NOW + 0.31) is None  # older than 3 cycles: stop
    assert not tr.update(_sample(NOW - 0.1))  # out of order: ignored
    assert tr.update(_sample(NOW + 0.4, x=1.0))  # fresh state returns
    assert tr.aligned(NOW + 0.45) is not None
    tr.set_alive(False)  # the leader's liveliness token went away
    assert tr.aligned(NOW + 0.45) is None
    tr.update(_sample(NOW + 0.5))
    assert tr.aligned(NOW + 0.5) is not None


def test_a_follower_sip_just_before_the_leaders_state_holds_it() -> None:
    tr = FL.LeaderTracker(0.3)
    tr.update(_sample(NOW))
    got = tr.aligned(NOW - 0.002)
    assert got is not None and got.state == _sample(NOW).state


# ---------------------------------------------------------------------------------------------
# The formation role

MISSION = load_mission(fixture("missions", "exp-line.yaml"))
PARAMS = builtin_params("p3dx-sh")
THETA = np.asarray(PARAMS.theta)


def _role(index: int, mission=MISSION, *, phase: float = 0.0, v_max: float = 1.2,
          w_max: float = 5.0, start: float = NOW) -> FL.FormationRole:
    return FL.FormationRole(mission, index, start_t=start, phase_s=phase, theta=THETA,
                            a=PARAMS.a_m, v_max=v_max, w_max=w_max, accel=(2.0, 5.2))


def _aligned(state: np.ndarray) -> FL.Aligned:
    s = tuple(float(v) for v in state)
    return FL.Aligned(s, 0.0, FL.LeaderSample(NOW, s, 0.2, NOW, NOW))  # type: ignore[arg-type]


def test_roles_give_exactly_the_full_formations_rows() -> None:
    """Decentralised: leader and followers on their own compute what the whole-formation
    controller computes for them (same states, same samples)."""
    n = MISSION.n_robots
    full = MissionController(MISSION, np.tile(THETA, (n, 1)), np.full(n, PARAMS.a_m),
                             np.full(n, 1.2), np.full(n, 5.0), np.tile((2.0, 5.2), (n, 1)))
    roles = [_role(i) for i in range(n)]
    rng = np.random.default_rng(3)
    states = np.array([[r.start[0], r.start[1], r.start[2], 0.0, 0.0] for r in MISSION.robots])
    for k in range(40):
        res = full.step(k, states)
        t = NOW + k * MISSION.t0_s
        for i, role in enumerate(roles):
            d = role.step(t, states[i], None if i == 0 else _aligned(states[0]))
            assert d.k == k and d.command is not None
            assert d.command == pytest.approx((res.uc[i], res.wc[i]), abs=1e-12)
            assert d.xi_d == pytest.approx(tuple(res.xi_d[i]))
        # The robots move as eq. (1) says, pushed around a little (the controller's own
        # latency estimates then agree across robots, which the pair's relies on).
        states = M.step(states, np.stack([res.uc, res.wc], axis=-1), np.tile(THETA, (n, 1)),
                        np.full(n, PARAMS.a_m), MISSION.t0_s)
        states[:, :2] += rng.normal(0, 0.005, (n, 2))


def test_the_role_evaluates_the_reference_at_the_sips_true_mission_time() -> None:
    phase = 0.037
    role = _role(0, phase=phase)
    zero = _role(0)
    for k in (0, 10, 55):
        t = NOW + k * MISSION.t0_s + phase
        # The role's k-th sample is the reference at mission time k*T0 + phase.
        assert role.cycle(t + 0.004) == k and role.cycle(t - 0.004) == k
        ref = MISSION.reference.sample(k * MISSION.t0_s + phase)
        shifted = role.view.reference.sample(k * MISSION.t0_s)
        assert (shifted.x, shifted.y) == pytest.approx((ref.x, ref.y))
        assert zero.view.reference.sample(k * MISSION.t0_s).x == \
            pytest.approx(MISSION.reference.sample(k * MISSION.t0_s).x)
    arr = role.view.reference.sample(np.array([0.0, 1.0]))
    assert np.allclose(arr.x, MISSION.reference.sample(np.array([phase, 1.0 + phase])).x)


def test_a_follower_without_its_leader_stops_and_resumes() -> None:
    role = _role(1)
    own = np.array([*MISSION.robots[1].start, 0.0, 0.0])
    lead = np.array([*MISSION.robots[0].start, 0.0, 0.0])
    assert role.step(NOW - 0.3, own, _aligned(lead)).mode == "waiting"
    d = role.step(NOW, own, _aligned(lead))
    assert d.mode == "track" and d.command != (0.0, 0.0)
    lost = role.step(NOW + 0.1, own, None)
    assert lost.mode == "leader-lost" and lost.command == (0.0, 0.0)
    assert role.stale_cycles == 1
    ctl = role.controller
    back = role.step(NOW + 0.2, own, _aligned(lead))
    assert back.mode == "track" and back.command is not None
    # The law starts afresh (its first command from rest, within one sample's ramp) with the
    # controller built once: nothing is built on the control path.
    assert abs(back.command[0]) <= 2.0 * MISSION.t0_s + 1e-9
    assert role.controller is ctl
    fresh = _role(1)
    assert fresh.step(NOW + 0.2, own, _aligned(lead)).command == back.command


def test_sips_in_one_cycle_step_once_and_the_mission_ends_stopped() -> None:
    short = dataclasses.replace(MISSION, duration_s=1.0)
    role = _role(0, short)
    own = np.array([*short.robots[0].start, 0.0, 0.0])
    assert role.step(NOW, own).k == 0
    assert role.step(NOW + 0.02, own).mode == "skip"  # a second SIP in the same cycle
    d = role.step(NOW + 0.3, own)
    assert d.k == 3 and role.missed == 2
    end = role.step(NOW + 1.0, own)
    assert end.mode == "done" and end.command == (0.0, 0.0) and role.finished
    assert role.step(NOW + 1.1, own).command is None


def test_no_mission_commands_beyond_the_robots_limits() -> None:
    wild = dataclasses.replace(MISSION, controller=dataclasses.replace(
        MISSION.controller, v_max_mps=50.0, w_max_dps=5000.0, point_speed_max_mps=50.0,
        kx=1.0, ky=1.0, ku=1.0, kw=1.0))
    role = _role(1, wild, v_max=0.3, w_max=0.5)
    rng = np.random.default_rng(1)
    for k in range(60):
        own = np.array([*rng.uniform(-20, 20, 2), rng.uniform(-3, 3), *rng.uniform(-1, 1, 2)])
        lead = np.array([*rng.uniform(-20, 20, 2), rng.uniform(-3, 3), *rng.uniform(-1, 1, 2)])
        d = role.step(NOW + k * 0.1, own, _aligned(lead))
        assert d.command is not None
        assert abs(d.command[0]) <= 0.3 and abs(d.command[1]) <= 0.5
    assert FL.clamp_command(float("nan"), 0.1, 1.0, 1.0) == (0.0, 0.0)
    assert FL.clamp_command(3.0, -9.0, 1.0, 2.0) == (1.0, -2.0)


def test_a_formation_change_reaches_the_running_controller() -> None:
    text = Path(fixture("missions", "exp-line.yaml")).read_text()
    data = FL.mission_data(text, "test")
    role = _role(1)
    msg = FL.FormationMsg("cli", NOW, 1, "m", 5.0, {"column": {"spacing_m": 0.9}}, 1.0)
    new_data, mission = FL.apply_formation_change(data, msg, "test")
    assert [c["t_s"] for c in new_data["formation"]] == [0, 5.0]
    role.change_formation(mission)
    # After the blend the follower's desired place is 0.9 m behind the leader.
    zd = role.controller.desired(7.0)
    assert zd[1, 1] == pytest.approx(0.9)
    bad = dataclasses.replace(msg, shape={"triangle": {"l2_m": -1}})
    with pytest.raises(MissionError, match="l2_m"):
        FL.apply_formation_change(data, bad, "test")


def test_missions_from_the_network_are_bounded() -> None:
    text = Path(fixture("missions", "exp-line.yaml")).read_text()
    assert FL.mission_from_text(text, "net").name == "exp-line"
    with pytest.raises(MissionError, match="longer than this daemon accepts"):
        FL.mission_from_text(text, "net", max_duration_s=10)
    bomb = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
        for p, c in zip("abcdefg", "bcdefgh", strict=True))
    # refused while parsing (the safe loader counts what aliases expand to), not after
    with pytest.raises(MissionError, match=rf"more than {FL.MAX_MISSION_NODES} values"):
        FL.mission_data(bomb, "net")
    with pytest.raises(MissionError, match="not valid YAML"):
        FL.mission_data("name: [unclosed", "net")


# ---------------------------------------------------------------------------------------------
# Configuration


@pytest.mark.parametrize("path", FLEET_FIXTURES, ids=lambda p: p.name)
def test_fixture_configs_load(path: Path) -> None:
    data = yaml.safe_load(path.read_text())
    if "robot" in data:
        cfg = FL.load_daemon_config(path)
        assert cfg.fleet == "demo" and cfg.bus.listen and not cfg.bus.multicast_scouting
        assert all(ep.startswith("tcp/127.0.0.1:") for ep in cfg.bus.listen + cfg.bus.connect)
    else:
        bus = FL.parse_bus_config(data["zenoh"], str(path))
        assert len(bus.connect) == 3


def _config(tmp_path: Path, **fields: object) -> Path:
    data = {"fleet": "f", "robot": "r1", "url": "socket://127.0.0.1:8101"}
    data.update(fields)
    data = {k: v for k, v in data.items() if v is not None}
    p = tmp_path / "daemon.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_daemon_config_defaults_and_paths(tmp_path: Path) -> None:
    cfg = FL.load_daemon_config(_config(tmp_path, log="logs/{robot}.mcap",
                                        pose={"x_m": 1, "y_m": 2, "yaw_deg": 90}))
    assert cfg.bus.listen == FL.DEFAULT_LISTEN and cfg.bus.connect == ()
    assert cfg.log == str(tmp_path / "logs/{robot}.mcap")
    assert cfg.pose == pytest.approx((1.0, 2.0, math.pi / 2))
    assert cfg.leader_timeout_cycles == 3.0
    z = FL.zenoh_config(cfg.bus)
    assert z["scouting"]["multicast"]["enabled"] is False
    assert z["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]


@pytest.mark.parametrize("fields, message", [
    ({"robot": None}, "robot: required field is missing"),
    ({"robot": "r 1"}, "robot: expected a name"),
    ({"url": 5}, "url: expected the robot's URL"),
    ({"zenoh": {"listen": ["127.0.0.1:7447"]}}, r"zenoh.listen\[0\]: expected an endpoint"),
    ({"zenoh": {"connect": ["tcp/127.0.0.1:99999"]}}, r"zenoh.connect\[0\]"),
    ({"zenoh": {"multicast_scouting": "yes"}}, "multicast_scouting: expected true or false"),
    ({"zenoh": {"mode": "router"}}, "zenoh.mode: expected peer or client"),
    ({"zenoh": {"listn": []}}, "zenoh.listn: unknown field .did you mean 'listen'"),
    ({"pose": {"x_m": 1}}, "pose.y_m: required field is missing"),
    ({"limits": {"v_max_mps": -1}}, r"limits.v_max_mps: expected a number in"),
    ({"safety": {"leader_timeout_cycles": 0}}, "safety.leader_timeout_cycles"),
    ({"log_rotate": {"max_mb": 0}}, r"log_rotate.max_mb: expected a number in"),
    ({"log_rotate": {"kep": 3}}, "log_rotate.kep: unknown field .did you mean 'keep'"),
    ({"fleat": "x"}, "fleat: unknown field .did you mean 'fleet'"),
])
def test_daemon_config_errors_name_file_and_field(tmp_path: Path, fields: dict[str, object],
                                                  message: str) -> None:
    path = _config(tmp_path, **fields)
    with pytest.raises(FL.ConfigError, match=message) as info:
        FL.load_daemon_config(path)
    assert str(path) in str(info.value)


def test_daemon_config_file_errors(tmp_path: Path) -> None:
    with pytest.raises(FL.ConfigError, match="cannot read"):
        FL.load_daemon_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("fleet: [unclosed\n")
    with pytest.raises(FL.ConfigError, match="bad.yaml:.*not valid YAML"):
        FL.load_daemon_config(bad)


def test_the_cli_reports_config_errors_in_one_line(tmp_path: Path) -> None:
    from p3dx.tools.cli import main

    path = _config(tmp_path, zenoh={"listen": ["nowhere"]})
    assert main(["daemon", str(path)]) == 2
    assert main(["fleet", "--fleet", "x", "--connect", "bogus", "stop"]) == 2


# ---------------------------------------------------------------------------------------------
# The bus (Zenoh on loopback, in this process)


def test_bus_publishes_states_and_tracks_liveliness() -> None:
    from p3dx.tools.bench_fleet import free_ports

    p1, p2 = free_ports(2)
    a = FL.Bus("t", FL.BusConfig((f"tcp/127.0.0.1:{p1}",), ()))
    b = FL.Bus("t", FL.BusConfig((f"tcp/127.0.0.1:{p2}",), (f"tcp/127.0.0.1:{p1}",)))
    try:
        got: list[tuple[bytes, str]] = []
        alive: list[tuple[str, bool]] = []
        b.subscribe(FL.state_key("t", "r1"), lambda p, k, t: got.append((p, k)))
        b.watch_alive("r1", lambda r, ok: alive.append((r, ok)))
        token = a.declare_alive("r1")
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            a.publish(FL.state_key("t", "r1"), b"hello")
            time.sleep(0.05)
        assert got[0] == (b"hello", "p3dx/t/r1/state")
        assert b.alive(1.0) == {"r1"}
        token.undeclare()
        while ("r1", False) not in alive and time.monotonic() < deadline:
            time.sleep(0.02)
        assert alive[0] == ("r1", True) and alive[-1] == ("r1", False)
    finally:
        b.close()
        a.close()


# ---------------------------------------------------------------------------------------------
# The daemon in this process, with a fake robot and a fake bus (tests/fleet_helpers.py)

_daemon, _sip, _control = make_daemon, sip, control




def test_the_daemon_leads_stops_on_estop_and_stays_stopped() -> None:
    d, fake, bus = _daemon("r1")
    try:
        now = time.time()
        _sip(d, now - 0.05, 0.0, 0.0, 0.0)
        _control(d, FL.StartMsg("cli", now, 1, "m-1", now, TEXT))
        assert d.role is not None and d.role.is_leader
        assert ("reset", MISSION.robots[0].start) not in fake.calls  # pose given: no reset
        for k in range(3):
            _sip(d, now + 0.05 + k * 0.1, 0.0, 0.0, 0.0)
        assert [c[0] for c in fake.commands()] == ["vel"] * 3
        assert bus.states()[-1].mode == "track" and bus.states()[-1].mission == "m-1"
        assert any(e.ref == "start:cli:1" for e in bus.events())  # acknowledged
        _control(d, FL.EStopMsg("cli", time.time(), 2, id="e-1"))
        assert fake.commands()[-1] == ("e_stop",)
        n = len(fake.calls)
        for k in range(3, 6):
            _sip(d, now + 0.05 + k * 0.1, 0.0, 0.0, 0.0)
        assert len(fake.commands()) == len([c for c in fake.calls[:n] if c[0] in
                                            ("vel", "stop", "e_stop")])  # nothing after it
        assert bus.states()[-1].mode == "estop"
        assert bus.states()[-1].estop == "e-1"
        # A stop for another mission is not ours; a new mission naming it clears the e-stop.
        _control(d, FL.StartMsg("cli", time.time(), 3, "m-2", time.time(), TEXT,
                                clears=("e-1",)))
        _sip(d, time.time() + 0.05, 0.0, 0.0, 0.0)
        assert fake.commands()[-1][0] == "vel" and not d.estopped
        _control(d, FL.StopMsg("cli", time.time(), 4, "m-1"))
        assert fake.commands()[-1][0] == "vel"
        _control(d, FL.StopMsg("cli", time.time(), 5, "m-2"))
        assert fake.commands()[-1] == ("stop",) and d.role is None
    finally:
        d.close()
    assert fake.calls[-1] == ("close",)


def test_the_daemon_follows_only_a_fresh_leader_on_its_mission() -> None:
    d, fake, bus = _daemon("r2")
    try:
        now = time.time()
        _sip(d, now - 0.03, *MISSION.robots[1].start)
        _control(d, FL.StartMsg("cli", now, 1, "m-1", now, TEXT))
        handler = bus.subs["p3dx/f/r1/state"]
        lead = MISSION.robots[0].start

        def leader(t: float, mission: str = "m-1", mode: str = "track", **kw: object) -> None:
            msg = FL.StateMsg("r1", t, 1, t, (lead[0], lead[1], lead[2], 0.0, 0.0), 0.2, mode,
                              mission=mission)
            payload = json.dumps({**json.loads(FL.encode(msg)), **kw}).encode()
            handler(payload, "p3dx/f/r1/state", time.time())  # type: ignore[operator]

        leader(now)
        _sip(d, now + 0.07, *MISSION.robots[1].start)
        assert bus.states()[-1].mode == "track" and fake.commands()[-1][0] == "vel"
        # States of another mission do not count as fresh.
        leader(now + 0.1, mission="other")
        _sip(d, now + 0.17, *MISSION.robots[1].start)
        _sip(d, now + 0.27, *MISSION.robots[1].start)
        assert bus.states()[-1].mode == "track"
        _sip(d, now + 0.37, *MISSION.robots[1].start)  # 0.37 s after the last fresh state
        assert bus.states()[-1].mode == "leader-lost"
        assert fake.commands()[-1] == ("vel", 0.0, 0.0)
        # Junk on the leader's key is counted and reported, and changes nothing.
        before = bus.states()[-1].rejected
        leader(now + 0.4, sender="r9")
        leader(now + 0.4, state=[0, 0, 0, 99.0, 0])
        handler(b"\x00junk", "p3dx/f/r1/state", time.time())  # type: ignore[operator]
        _sip(d, now + 0.47, *MISSION.robots[1].start)
        last = bus.states()[-1]
        assert last.rejected == before + 3 and last.mode == "leader-lost"
        assert "rejected" in (last.error or "")
        # Fresh state again: the follower resumes.
        leader(now + 0.5)
        _sip(d, now + 0.57, *MISSION.robots[1].start)
        assert bus.states()[-1].mode == "track"
        # A leader that says it cannot lead (link lost, motors off, stalled, e-stopped, or
        # stopped): the follower stops at once, and resumes only on a newer running state.
        for i, mode in enumerate(("lost", "motors-off", "stalled", "estop", "stopped")):
            t = now + 0.6 + 0.2 * i
            time.sleep(max(0.0, t - 0.5 - time.time()))  # SIP times stay within the skew
            leader(t, mode=mode)
            assert fake.commands()[-1] == ("stop",), mode
            _sip(d, t + 0.07, *MISSION.robots[1].start)
            assert bus.states()[-1].mode == "leader-lost", mode
            leader(t + 0.1)
            _sip(d, t + 0.17, *MISSION.robots[1].start)
            assert bus.states()[-1].mode == "track", mode
        assert any("reports lost" in e.text for e in bus.events())
        # The leader's token goes: the follower stops at once, not at its next SIP.
        bus.alive_handlers["r1"]("r1", False)  # type: ignore[operator]
        assert fake.commands()[-1] == ("stop",)
        leader(now + 1.7)
        _sip(d, now + 1.77, *MISSION.robots[1].start)
        assert bus.states()[-1].mode == "track"  # a state from it is the leader being back
    finally:
        d.close()


def test_the_daemon_refuses_what_it_cannot_obey() -> None:
    d, fake, bus = _daemon("r3")
    try:
        now = time.time()
        _control(d, FL.StartMsg("cli", now, 1, "late", now - 5.0, TEXT))
        _control(d, FL.StartMsg("cli", now, 2, "far", now + 3600.0, TEXT))
        _control(d, FL.StartMsg("cli", now, 3, "bad", now + 1.0, "name: [oops"))
        _control(d, FL.StartMsg("cli", now, 4, "huge", now + 1.0,
                                TEXT.replace("duration_s: 40", "duration_s: 100000")))
        assert d.role is None
        assert d.counters.snapshot()["rejected"] == {"mission": 4}
        errors = [e for e in bus.events() if e.level == "error"]
        assert [e.ref for e in errors] == [f"start:cli:{i}" for i in (1, 2, 3, 4)]
        assert "start time passed" in errors[0].text and "not valid YAML" in errors[2].text
        other = yaml.safe_load(TEXT)
        other["robots"] = other["robots"][:2]
        other["formation"][0]["shape"] = {"column": {"spacing_m": 1.0}}
        _control(d, FL.StartMsg("cli", now, 5, "pair", now + 1.0, yaml.safe_dump(other)))
        assert d.role is None and "not in it" in bus.events()[-1].text
        _control(d, FL.FormationMsg("cli", now, 6, "nope", 1.0, {"column": {"spacing_m": 1}}))
        assert "not running it" in bus.events()[-1].text
        d.on_control(FL.encode(FL.StateMsg("x", now, 1, now, (0, 0, 0, 0, 0), 0.2, "idle")),
                     "p3dx/f/mission", time.time())
        assert d.counters.snapshot()["rejected"]["schema"] == 1
        assert not fake.commands()
    finally:
        d.close()


# ---------------------------------------------------------------------------------------------
# End to end: three emulated robots, three daemons as processes, the fleet CLI


def _first(commands: list, name: str, pred=lambda f: True) -> float | None:
    for t, n, fields in commands:
        if n == name and pred(fields):
            return t
    return None


def _speed_after(h, robot: str, t0: float, t1: float) -> float:
    t, s = h.world.truth_array(h.names.index(robot))
    mask = (t >= t0) & (t <= t1)
    return float(np.max(np.abs(s[mask, 3]))) if mask.any() else math.nan


def _wait(pred, timeout: float, step: float = 0.02) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return pred()


def _malformed(h, t: float) -> tuple[int, int]:
    """Junk on the mission key (every daemon) and on the leader's state key (the followers)."""
    bus = h.bus()
    mkey, skey = FL.mission_key(h.fleet), FL.state_key(h.fleet, "r1")
    good = json.loads(FL.encode(FL.StateMsg("r1", t, 10**6, t - 0.01,
                                            (0.0, 0.0, 0.0, 0.3, 0.0), 0.2, "track")))
    junk_mission = [
        b"\xff\xfe garbage",
        b"[1, 2, 3]",
        json.dumps({"v": 1, "type": "estop", "sender": "x", "t": t, "seq": 1}).encode(),
        b'{"v": 1, "type": "start", "sender": "x", "t": 1.7e9, "seq": 1, "id": "m",'
        b' "start_t": NaN, "mission_yaml": ""}',
        json.dumps({"v": 1, "type": "estop", "sender": "bad sender!", "t": t,
                    "seq": 1}).encode(),
        FL.encode(FL.StartMsg("x", t, 1, "evil", t + 1.0, "name: [not a mission")),
        FL.encode(FL.StateMsg("x", t, 1, t, (0, 0, 0, 0, 0), 0.2, "track")),
    ]
    junk_state = [dict(good, sender="r9"),
                  dict(good, state=[1e9, 0.0, 0.0, 0.3, 0.0]),
                  dict(good, state=[0.0, 0.0, 0.0, 50.0, 0.0]),
                  dict(good, t=t + 100.0, t_sip=t + 100.0)]
    for payload in junk_mission:
        bus.publish(mkey, payload)
    for obj in junk_state:
        bus.publish(skey, json.dumps(obj).encode())
    return len(junk_mission), len(junk_state)


@pytest.mark.timeout(180)
def test_three_daemons_fly_a_formation_and_stop_safely(tmp_path: Path) -> None:
    from p3dx.tools.bench_fleet import FleetHarness, mission_text, truth_errors

    path = Path(fixture("missions", "exp-line.yaml"))
    duration = 33.0
    mission = dataclasses.replace(MISSION, duration_s=duration)
    (tmp_path / "a.yaml").write_text(mission_text(path, duration))
    seen: dict[str, list] = {}

    def on_state(payload: bytes, key: str, t_rx: float) -> None:
        msg = FL.decode(payload)
        seen.setdefault(msg.sender, []).append((t_rx, msg))

    with FleetHarness(mission, tmp_path, fleet="e2e") as h:
        h.bus().subscribe(f"p3dx/{h.fleet}/*/state", on_state)
        assert _wait(lambda: len(seen) == 3, 5.0), "the observer sees no states"
        status = h.cli("status", "--once")
        assert status.returncode == 0 and all(f"{r}      idle" in status.stdout
                                              for r in h.names), status.stdout + status.stderr
        started = h.cli("start", str(tmp_path / "a.yaml"), "--in", "1.5", "--detach")
        assert started.returncode == 0, started.stdout + started.stderr
        assert _wait(lambda: seen["r1"][-1][1].t_s is not None, 5.0)
        last = seen["r1"][-1][1]
        start_t = last.t_sip - last.t_s

        # A malformed message changes nothing: counted, the robots keep going.
        time.sleep(max(0.0, start_t + 20.0 - time.time()))
        n_mission, n_state = _malformed(h, time.time())
        assert _wait(lambda: all(seen[r][-1][1].rejected >= n_mission + (n_state if r != "r1"
                                                                         else 0)
                                 for r in h.names), 2.0)
        assert seen["r1"][-1][1].rejected == n_mission
        assert seen["r2"][-1][1].rejected == n_mission + n_state

        # The leader freezes for 0.5 s (SIGSTOP, shorter than LEADER_GONE_S): the followers
        # stop, then resume.
        time.sleep(max(0.0, start_t + 30.2 - time.time()))
        t_freeze = h.signal("r1", signal.SIGSTOP)
        time.sleep(0.5)
        t_thaw = h.signal("r1", signal.SIGCONT)

        # p3dx fleet estop: every robot gets E_STOP within 0.2 s.
        time.sleep(max(0.0, start_t + 32.0 - time.time()))
        estop = h.cli("estop")
        assert estop.returncode == 0, estop.stdout + estop.stderr
        assert "estop: accepted by r1, r2, r3" in estop.stdout
        time.sleep(1.5)
        after_estop = time.time()

        # Mission B from where the robots stand: kill the leader's daemon (SIGKILL) there.
        truth = {r: h.world.truth_array(i)[1][-1] for i, r in enumerate(h.names)}
        lead = truth["r1"]
        b_text = mission_text(path, 10.0, name="exp-line-b", reference={
            "start": {"x_m": float(lead[0]), "y_m": float(lead[1]), "heading_deg": 0.0},
            "segments": [{"line": {"speed_mps": 0.3, "duration_s": 10.0}}]})
        (tmp_path / "b.yaml").write_text(b_text)
        started = h.cli("start", str(tmp_path / "b.yaml"), "--in", "1.0", "--detach")
        assert started.returncode == 0, started.stdout + started.stderr
        assert _wait(lambda: seen["r1"][-1][1].mission != last.mission
                     and seen["r1"][-1][1].t_s is not None, 5.0)
        b = seen["r1"][-1][1]
        start_b = b.t_sip - b.t_s
        # A formation change on the way: the triangle opens from 60 to 90 degrees.
        changed = h.cli("formation", "{triangle: {l2_m: 0.8, l3_m: 0.8, theta_f_deg: 90}}",
                        "--in", "0.3", "--blend", "0.5")
        assert changed.returncode == 0, changed.stdout + changed.stderr
        t_change = float(changed.stdout.split("mission time ")[1].split(" s")[0])
        # The kill after the blend (the CLI may start slowly under load), while B still runs.
        t_kill_s = max(3.5, t_change + 1.2)
        assert t_kill_s < 8.0, changed.stdout
        time.sleep(max(0.0, start_b + t_kill_s - time.time()))
        t_kill = h.signal("r1", signal.SIGKILL)
        time.sleep(2.5)
        codes = h.stop_daemons()
        end = time.time()

        # --- formation errors against the emulator's truth, steady window 15-30 s
        report: dict[str, object] = {}
        errors = truth_errors(mission, h.world, start_t, window=(15.0, 30.0))
        report["ss_max_mm"] = {r: round(e["ss_max_mm"], 2) for r, e in errors.items() if e}
        for robot, e in errors.items():
            assert e is not None and e["samples"] > 100, robot
            assert e["ss_max_mm"] <= 40.0, (robot, errors)
        # and the malformed messages did not stop anybody
        for robot in h.names:
            modes = {m.mode for t, m in seen[robot] if start_t + 19 <= m.t_sip <= start_t + 30}
            assert modes == {"track"}, (robot, modes)
        rejected = [r.data["reason"] for r in h.records("r2", "/fleet/rejected")]
        assert sorted(set(rejected)) == ["clock", "malformed", "mission", "range", "schema",
                                         "sender", "version"]

        # --- leader frozen: followers command zero within 0.5 s, resume after it returns
        for robot in ("r2", "r3"):
            cmds = h.commands(robot, after=t_freeze)
            t_zero = _first(cmds, "VEL", lambda f: f["value"] == 0)
            assert t_zero is not None and t_zero - t_freeze <= 0.5, (robot, t_zero - t_freeze)
            report[f"{robot} stop after leader froze s"] = round(t_zero - t_freeze, 3)
            moving = [c for c in h.commands(robot, after=t_thaw)
                      if c[1] == "VEL" and c[2]["value"] != 0]
            assert moving and moving[0][0] - t_thaw <= 0.5, robot
            modes = [m.mode for t, m in seen[robot] if t_freeze <= t <= t_thaw + 0.8]
            assert "leader-lost" in modes and modes[-1] == "track", (robot, modes)

        # --- e-stop: E_STOP at every firmware within 0.2 s of the message; robots at rest
        control = [r.data for r in h.records("r2", "/fleet/control") if r.data["type"] == "estop"]
        t_msg = control[0]["t"]
        for robot in h.names:
            t_e = _first(h.commands(robot, after=t_msg - 0.01), "E_STOP")
            assert t_e is not None and t_e - t_msg <= 0.2, (robot, t_e and t_e - t_msg)
            report[f"{robot} E_STOP after message s"] = round(t_e - t_msg, 4)
            assert _speed_after(h, robot, after_estop - 0.2, after_estop) < 0.02, robot

        # --- leader killed: followers command zero within 0.5 s and come to rest
        for robot in ("r2", "r3"):
            before = _speed_after(h, robot, t_kill - 0.5, t_kill)
            assert before > 0.1, (robot, before)  # it was moving in mission B
            t_zero = _first(h.commands(robot, after=t_kill), "VEL", lambda f: f["value"] == 0)
            assert t_zero is not None and t_zero - t_kill <= 0.5, (robot, t_zero - t_kill)
            report[f"{robot} stop after leader killed s"] = round(t_zero - t_kill, 4)
            assert _speed_after(h, robot, t_kill + 1.5, t_kill + 2.4) < 0.02, robot

        print(report)

        # --- the formation change: r2's desired bearing turned by (90 - 60) / 2 degrees
        formation = [r.data for r in h.records("r2", "/mission/formation")
                     if r.data["mission"] == b.mission]
        before = [f["zd"][1][0] for f in formation if f["t_s"] < t_change - 0.05]
        after = [f["zd"][1][0] for f in formation if f["t_s"] > t_change + 0.6]
        turned = math.degrees(abs(math.remainder(after[0] - before[-1], 2 * math.pi)))
        assert turned == pytest.approx(15.0, abs=0.5), turned

        # --- SIGTERM: the followers' daemons exit cleanly, robots told ENABLE 0 and CLOSE
        assert codes["r1"] == -signal.SIGKILL
        assert codes["r2"] == 0 and codes["r3"] == 0, codes
        for robot in ("r2", "r3"):
            names = [c[1] for c in h.commands(robot, after=end - 3.0)]
            assert "CLOSE" in names and ("ENABLE" in names), (robot, names[-5:])
        # The logs are MCAP with the formation, the commands and the fleet's messages.
        topics = {r.topic for r in h.records("r3")}
        assert {"/mission/formation", "/r3/command", "/r3/fleet/cycle", "/fleet/control",
                "/fleet/event", "/r3/pose", "/r3/raw/rx"} <= topics


def test_a_daemon_config_says_when_its_log_rotates(tmp_path: Path) -> None:
    cfg = FL.load_daemon_config(_config(tmp_path, log_rotate={"max_mb": 10, "max_hours": 2,
                                                              "keep": 5}))
    r = cfg.log_rotation
    assert (r.max_bytes, r.max_age_s, r.keep) == (10 * 1024 * 1024, 7200.0, 5)
    default = FL.load_daemon_config(_config(tmp_path)).log_rotation
    assert default.max_bytes == 100 * 1024 * 1024 and default.keep == 14
