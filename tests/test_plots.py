"""The figures a user looks at: the reference visible, every line labelled, the mission named,
no figure replaced unasked; a daemon's log drawn one mission at a time, and several robots'
logs of one mission drawn together."""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx.tools import cli
from p3dx.tools import run as run_tool

matplotlib.use("Agg")


def _short_run(mission: str, duration: float):  # -> MissionRun, Mission
    args = argparse.Namespace(mission=mission, robot=[], realtime=False, log=None, plot=None,
                              json=True, law=None, robust=False, duration=duration, params=None)
    m = run_tool.resolve_mission(args)
    result, _ = run_tool.execute(m, args, progress=False)
    return result, m


def test_the_reference_is_drawn_over_the_robots_and_the_mission_named() -> None:
    import matplotlib.pyplot as plt

    from p3dx.plots import figure_run

    result, mission = _short_run("sim-eight", 20.0)
    fig = figure_run(mission, result.record, result.names)
    try:
        ax = fig.axes[0]
        lines = {line.get_label(): line for line in ax.get_lines()}
        ref = lines["reference"]
        # The leader follows the reference within millimetres: drawn under r1, it is hidden.
        assert ref.get_zorder() > max(lines[n].get_zorder() for n in result.names)
        assert ref.get_linestyle() not in ("-", "None")
        assert ax.get_title().startswith("sim-eight:")
    finally:
        plt.close(fig)


def test_plot_of_a_log_titles_it_with_the_mission_and_never_overwrites_unasked(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from p3dx.tools.plot import read_mission_log

    log = tmp_path / "my-log-name.mcap"
    assert cli.main(["run", "exp-line", "--duration", "5", "--log", str(log), "--json"]) == 0
    _, names, info = read_mission_log(str(log))
    assert info["name"] == "exp-line" and names == ["r1", "r2", "r3"]
    png = tmp_path / "my-log-name.png"
    png.write_bytes(b"a figure someone keeps")
    capsys.readouterr()
    assert cli.main(["plot", str(log)]) == 2
    assert f"figure {png}: the file exists; not replacing it (--overwrite" in \
        capsys.readouterr().err
    assert png.read_bytes() == b"a figure someone keeps"
    assert cli.main(["plot", str(log), "--overwrite"]) == 0
    assert png.read_bytes().startswith(b"\x89PNG")
    png.write_bytes(b"again")
    assert cli.main(["plot", str(log), "--force"]) == 0  # the older spelling of --overwrite
    assert png.read_bytes().startswith(b"\x89PNG")


def test_the_calibration_residuals_say_which_is_u_and_which_omega() -> None:
    import matplotlib.pyplot as plt

    from p3dx import calibration as C
    from p3dx.calibration.figure import figure_fit
    from p3dx.calibration.session import emulated_robot, run_excitation
    from p3dx.emulator import Faults
    from p3dx.params import builtin_params

    builder = C.RecordingBuilder("robot")
    link = emulated_robot(Faults(velocity_noise_mps=0.005), 1, builder)
    run_excitation(link, "2x2", quick=True, on_marker=builder.marker)
    cal = C.calibrate(builder.build(), builtin_params("p3dx-sh"), latency_s=0.0)
    fig = figure_fit(cal)
    try:
        legends = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in fig.axes]
        assert legends == [["measured", "simulated"], ["measured", "simulated"],
                           ["u (mm/s)", "ω (deg/s)"]]
    finally:
        plt.close(fig)


# ---------------------------------------------------------------------------------------------
# Daemon logs: three emulated robots, three daemons in this process on loopback Zenoh, two
# short missions (the first runs to its end, the second is e-stopped), then the plots.

A_S, B_S, B_ESTOP_S = 2.5, 3.0, 1.5  # mission A's length; B's length and when it is e-stopped


@pytest.fixture(scope="module")
def daemon_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    import math
    import threading
    import time

    from p3dx import fleet as FL
    from p3dx.control.mission import load_mission
    from p3dx.emulator import RobotSpec, Server
    from p3dx.fleet.daemon import Daemon
    from p3dx.mission.runner import axle_start
    from p3dx.params import builtin_params
    from p3dx.paths import fixture
    from p3dx.tools.bench_fleet import RecordingWorld, free_ports, mission_text

    where = tmp_path_factory.mktemp("daemon-logs")
    path = Path(fixture("missions", "exp-line.yaml"))
    mission = load_mission(path)
    a_m = builtin_params("p3dx-sh").a_m
    poses = [axle_start(r.start, a_m) for r in mission.robots]
    names = [r.name for r in mission.robots]
    world = RecordingWorld([RobotSpec(name=n, pose=p) for n, p in zip(names, poses, strict=True)])
    server = Server(world, tcp_base=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    eps = [f"tcp/127.0.0.1:{p}" for p in free_ports(len(names) + 1)]
    daemons: list[Daemon] = []
    seen: dict[str, FL.StateMsg] = {}
    operator = None
    seq = iter(range(1, 1000))

    def start(mid: str, text: str) -> float:
        now = time.time()
        msg = FL.StartMsg("tester", now, next(seq), mid, now + 0.5, text)
        deadline = time.monotonic() + 5.0
        while not all(s.mission == mid for s in seen.values()) or len(seen) < len(names):
            operator.publish(FL.mission_key("plots"), FL.encode(msg))  # re-sent: idempotent
            time.sleep(0.1)
            assert time.monotonic() < deadline, f"the daemons never took mission {mid}"
        return msg.start_t

    try:
        for i, name in enumerate(names):
            x, y, yaw = poses[i]
            ep = server.endpoints[i].tcp
            assert ep is not None
            cfg = FL.parse_daemon_config({
                "fleet": "plots", "robot": name, "url": f"socket://127.0.0.1:{ep[1]}",
                "pose": {"x_m": x, "y_m": y, "yaw_deg": math.degrees(yaw)},
                "zenoh": {"listen": [eps[i]], "connect": eps[:i]}})
            d = Daemon(cfg, log_file=str(where / f"{name}.mcap"))
            d.start()
            daemons.append(d)
        operator = FL.Bus("plots", FL.BusConfig((eps[-1],), tuple(eps[:-1])))
        operator.subscribe("p3dx/plots/*/state",
                           lambda p, k, t: seen.__setitem__(FL.robot_of_key(k), FL.decode(p)))
        t_a = start("a-1", mission_text(path, A_S))
        while not all(s.mode == "done" for s in seen.values()):
            time.sleep(0.05)
            assert time.time() < t_a + A_S + 3.0, {r: s.mode for r, s in seen.items()}
        # B from where the leader stands (truth), so that no robot drives back.
        lead = world.truth_array(0)[1][-1]
        t_b = start("b-2", mission_text(path, B_S, name="exp-line-b", reference={
            "start": {"x_m": float(lead[0]), "y_m": float(lead[1]), "heading_deg": 0.0},
            "segments": [{"line": {"speed_mps": 0.3, "duration_s": B_S}}]}))
        time.sleep(max(0.0, t_b + B_ESTOP_S - time.time()))
        operator.publish(FL.mission_key("plots"),
                         FL.encode(FL.EStopMsg("tester", time.time(), next(seq), "test")))
        while not all(s.mode == "estop" for s in seen.values()):
            time.sleep(0.05)
            assert time.time() < t_b + B_ESTOP_S + 2.0, {r: s.mode for r, s in seen.items()}
    finally:
        if operator is not None:
            operator.close()
        for d in daemons:
            d.close()
        server.stop()
        thread.join(2.0)
        server.close()
    return {"dir": where, "logs": {n: where / f"{n}.mcap" for n in names},
            "lead_b": (float(lead[0]), float(lead[1])), "t0": mission.t0_s}


def test_each_mission_of_a_daemon_log_is_delimited(daemon_logs: dict) -> None:
    from p3dx.log import read

    for robot, log in daemon_logs["logs"].items():
        marks = [(r.topic, r.data["mission"], r.data.get("how")) for r in read(log)
                 if r.topic in ("/mission/info", "/mission/end")]
        assert marks == [("/mission/info", "a-1", None), ("/mission/end", "a-1", "done"),
                         ("/mission/info", "b-2", None), ("/mission/end", "b-2", "estop")], \
            (robot, marks)
        info = [r.data for r in read(log) if r.topic == "/mission/info"]
        assert [i["name"] for i in info] == ["exp-line", "exp-line-b"]
        assert all(i["robot"] == robot and i["robots"] == ["r1", "r2", "r3"] for i in info)


def _cycles(log: Path, mission: str) -> list[dict]:
    from p3dx.log import read

    return [r.data for r in read(log)
            if r.topic == "/mission/formation" and r.data["mission"] == mission]


def _drawn(plot) -> dict[str, tuple]:  # robot -> (t of its error line, its trajectory x, y)
    """What the figure draws for each robot (its lines' data, not pixels), and under
    "shapes" the formation snapshots (unlabelled solid lines) as arrays of points."""
    import matplotlib.pyplot as plt

    from p3dx.plots import figure_run

    fig = figure_run(None, plot.record, plot.names, title=plot.title)
    try:
        ax_xy, ax_err = fig.axes[0], fig.axes[1]
        xy = {ln.get_label(): ln for ln in ax_xy.get_lines()}
        err = {ln.get_label(): ln for ln in ax_err.get_lines()}
        out: dict[str, tuple] = {
            n: (np.asarray(err[n].get_xdata(), float), np.asarray(xy[n].get_xdata(), float),
                np.asarray(xy[n].get_ydata(), float)) for n in plot.names}
        out["shapes"] = tuple(np.asarray(ln.get_xydata()) for ln in ax_xy.get_lines()
                              if ln.get_label().startswith("_") and ln.get_linestyle() == "-")
        return out
    finally:
        plt.close(fig)


def test_a_daemon_log_draws_each_mission_on_its_own_from_its_start(
        daemon_logs: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from p3dx.tools.plot import mission_plots

    log = tmp_path / "r2.mcap"
    log.write_bytes(daemon_logs["logs"]["r2"].read_bytes())
    capsys.readouterr()
    assert cli.main(["plot", str(log)]) == 0
    outs = capsys.readouterr().out.split()
    assert outs == [str(tmp_path / "r2-a-1.png"), str(tmp_path / "r2-b-2.png")]
    assert all(Path(o).read_bytes().startswith(b"\x89PNG") for o in outs)
    plots = mission_plots([str(log)])
    t0 = daemon_logs["t0"]
    assert [p.mission for p in plots] == ["a-1", "b-2"]
    for plot in plots:
        assert plot.names == ["r1", "r2"]  # a follower's log: its leader as it used it
        end = plot.segments[0].end
        assert plot.title.startswith({"a-1": "exp-line (id a-1, done at ",
                                      "b-2": "exp-line-b (id b-2, estop at "}[plot.mission])
        assert end["t_s"] >= (A_S if plot.mission == "a-1" else B_ESTOP_S) - t0
        logged = _cycles(log, plot.mission)
        drawn = _drawn(plot)
        for robot in plot.names:
            t, x, y = drawn[robot]
            t = t[np.isfinite(t)]
            # The mission's own time, from its start (the first step within a cycle of it,
            # or a few later if the leader's first state came late), forward only, and no
            # further than it ran: no line goes back to another mission's time.
            assert np.array_equal(t, [c["t_s"] for c in logged])
            assert -t0 <= t[0] <= 0.5, (plot.mission, robot, t[0])
            assert np.all(np.diff(t) > 0) and t[-1] <= end["t_s"] + t0
            j = logged[0]["names"].index(robot)
            assert np.array_equal(x[np.isfinite(x)], [c["xy"][j][0] for c in logged])
            assert np.array_equal(y[np.isfinite(y)], [c["xy"][j][1] for c in logged])
    # B starts where the leader stood at A's end: A's trajectory is not in B's figure.
    b_r1 = _drawn(plots[1])["r1"]
    assert np.hypot(b_r1[1][0] - daemon_logs["lead_b"][0], b_r1[2][0] - daemon_logs["lead_b"][1]) \
        < 0.3


def test_mission_picks_one_by_number_or_id(daemon_logs: dict, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    from p3dx.tools.plot import mission_plots

    log = str(daemon_logs["logs"]["r1"])
    out = tmp_path / "pick.png"
    assert cli.main(["plot", log, "--mission", "2", "--out", str(out)]) == 0
    assert capsys.readouterr().out.split() == [str(out)] and out.is_file()
    assert [p.mission for p in mission_plots([log], "b-2")] == ["b-2"]
    assert [p.mission for p in mission_plots([log], "1")] == ["a-1"]
    assert cli.main(["plot", log, "--mission", "3", "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "no mission '3'" in err and "1 = exp-line (id a-1, done" in err
    assert not (tmp_path / "x.png").exists()


def test_several_robots_logs_draw_each_mission_together(
        daemon_logs: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from p3dx.tools.plot import mission_plots

    logs = {r: tmp_path / p.name for r, p in daemon_logs["logs"].items()}
    for r, p in logs.items():
        p.write_bytes(daemon_logs["logs"][r].read_bytes())
    paths = [str(logs[r]) for r in ("r1", "r2", "r3")]
    capsys.readouterr()
    assert cli.main(["plot", *paths]) == 0
    assert capsys.readouterr().out.split() == [str(tmp_path / "a-1.png"),
                                               str(tmp_path / "b-2.png")]
    assert cli.main(["plot", *paths]) == 2  # both exist: nothing replaced unasked
    assert "a-1.png, " in capsys.readouterr().err
    for plot in mission_plots(paths):
        assert plot.names == ["r1", "r2", "r3"]
        assert plot.sources == {r: str(logs[r]) for r in plot.names}  # each robot its own
        drawn = _drawn(plot)
        for robot in plot.names:
            own = _cycles(logs[robot], plot.mission)
            j = own[0]["names"].index(robot)
            x = drawn[robot][1]
            assert np.array_equal(x[np.isfinite(x)], [c["xy"][j][0] for c in own]), robot
        # The formation as three robots: every snapshot a closed triangle of them.
        shapes = drawn["shapes"]
        assert len(shapes) == 8 and all(len(s) == 4 and np.array_equal(s[0], s[-1])
                                        for s in shapes)


def test_older_daemon_logs_split_by_mission_id_and_gaps_stay_gaps(tmp_path: Path) -> None:
    """No /mission/info or /mission/end (logs from before them): the id in every cycle
    splits the missions; a step not logged is a gap, a cycle logged after its end counts."""
    from p3dx.log import LogWriter
    from p3dx.tools.plot import mission_plots

    log = tmp_path / "old.mcap"

    def cycle(w: LogWriter, mission: str, k: int, t_s: float | None, t: float,
              names: tuple[str, ...] = ("r1", "r2")) -> None:
        me, lead = [0.1 * k, 1.0, 0.0, 0.3, 0.0], [0.1 * k, 0.0, 0.0, 0.3, 0.0]
        w.message("/mission/formation", t, {
            "k": k, "t_s": t_s, "names": list(names), "robot": "r2", "mission": mission,
            "xy": [lead[:2], me[:2]], "psi": [0.0, 0.0], "measured": [lead, me],
            "xi_d": [[0.1 * k, 0.0], [0.1 * k, 1.0]], "z": [0, 0], "zd": [0, 0],
            "mode": "track"}, "p3dx.Formation")

    with LogWriter(str(log)) as w:
        for k in (0, 1, 2, 4, 5):  # step 3 missing
            cycle(w, "m-1", k, 0.1 * k + 0.01, 1000.0 + 0.1 * k)
        for k in range(3):
            cycle(w, "m-2", k, 0.1 * k - 0.02, 2000.0 + 0.1 * k)
        # As daemons logged a cycle an e-stop cut short: the robot alone named, no t_s.
        cycle(w, "m-2", 3, None, 2000.3, names=("r2",))
    first, second = mission_plots([str(log)])
    assert (first.mission, second.mission) == ("m-1", "m-2")
    assert first.record.t.shape == (6,) and np.isnan(first.record.t[3])
    assert np.isnan(first.record.xy[3]).all()  # the lines break there
    assert second.record.t[0] == pytest.approx(-0.02)
    assert second.names == ["r1", "r2"] and second.record.xy[3, 1, 1] == 1.0  # its own y
    assert np.isnan(second.record.xy[3, 0]).all()


def test_a_cycle_stopped_while_its_command_goes_out_names_its_robots(tmp_path: Path) -> None:
    """An e-stop between a follower's step and its log record (here: as the command goes
    out) must not relabel the cycle: its leader's state was logged as the follower's."""
    import json
    import time

    from fleet_helpers import MISSION, TEXT, control, make_daemon, sip

    from p3dx import fleet as FL
    from p3dx.log import LogWriter, read

    d, fake, bus = make_daemon("r2")
    d.writer = LogWriter(str(tmp_path / "r2.mcap"))
    try:
        now = time.time()
        sip(d, now - 0.03, *MISSION.robots[1].start)
        control(d, FL.StartMsg("cli", now, 1, "m-1", now, TEXT))
        lead = MISSION.robots[0].start
        state = FL.StateMsg("r1", now, 1, now, (lead[0], lead[1], lead[2], 0.0, 0.0), 0.2,
                            "track", mission="m-1")
        bus.subs["p3dx/f/r1/state"](FL.encode(state), "p3dx/f/r1/state", time.time())
        sent = fake.set_velocity

        def estop_as_it_goes_out(v: float, w: float) -> bool:
            d.estop("while the command went out")
            return sent(v, w)

        fake.set_velocity = estop_as_it_goes_out  # type: ignore[method-assign]
        sip(d, now + 0.07, *MISSION.robots[1].start)
    finally:
        d.close()
    rows = [r.data for r in read(tmp_path / "r2.mcap") if r.topic == "/mission/formation"]
    assert len(rows) == 1
    assert rows[0]["names"] == ["r1", "r2"] and len(rows[0]["measured"]) == 2, \
        json.dumps(rows[0])[:300]
    assert rows[0]["mission"] == "m-1" and rows[0]["t_s"] == pytest.approx(0.07, abs=1e-3)
    assert rows[0]["xy"][1] == pytest.approx(list(MISSION.robots[1].start[:2]), abs=1e-6)


@st.composite
def _daemon_missions(draw: st.DrawFn) -> list[tuple[str, list[int], float, bool]]:
    """Missions as a daemon logs them: (id, the steps it logged, its phase, ended?)."""
    n = draw(st.integers(1, 4))
    ids = draw(st.lists(st.sampled_from(["m-1", "m-2", "x", "exp-line-12"]), min_size=n,
                        max_size=n))
    out = []
    for mid in ids:
        steps = sorted(draw(st.sets(st.integers(0, 30), min_size=0, max_size=12)))
        out.append((mid, steps, draw(st.floats(-0.04, 0.04)), draw(st.booleans())))
    return out


@given(missions=_daemon_missions())
@settings(max_examples=25, deadline=None)
def test_missions_read_back_as_they_were_logged(
        missions: list[tuple[str, list[int], float, bool]],
        tmp_path_factory: pytest.TempPathFactory) -> None:
    """Any sequence of missions (ids repeating, steps missing, some never ended, some with
    no step at all): one figure per mission with a step, in order, each on its own times,
    a gap (NaN) exactly at every step it did not log, nothing from another mission."""
    from p3dx.log import LogWriter
    from p3dx.tools.plot import mission_plots

    log = tmp_path_factory.mktemp("gen") / "r1.mcap"
    t_wall = 1.7e9
    with LogWriter(str(log)) as w:
        for i, (mid, steps, phase, ended) in enumerate(missions):
            t_wall += 100.0
            w.message("/mission/info", t_wall - 1.0, {
                "robot": "r1", "mission": mid, "name": f"n{i}", "robots": ["r1"],
                "start_t": t_wall, "t0_s": 0.1}, "p3dx.Mission")
            for k in steps:
                t_s = 0.1 * k + phase
                w.message("/mission/formation", t_wall + t_s, {
                    "k": k, "t_s": t_s, "names": ["r1"], "robot": "r1", "mission": mid,
                    "xy": [[float(i), 0.1 * k]], "psi": [0.0],
                    "measured": [[float(i), 0.1 * k, 0.0, 0.3, 0.0]],
                    "xi_d": [[float(i), 0.1 * k]], "z": [[0, 0]], "zd": [[0, 0]],
                    "mode": "track"}, "p3dx.Formation")
            if ended:
                w.message("/mission/end", t_wall + 5.0, {"robot": "r1", "mission": mid,
                                                         "how": "done", "t_s": 5.0},
                          "p3dx.MissionEvent")
    drawn = [(i, m) for i, m in enumerate(missions) if m[1]]
    if not drawn:
        with pytest.raises(cli.ToolError, match="no mission in it has a cycle"):
            mission_plots([str(log)])
        return
    skipped: list[str] = []
    plots = mission_plots([str(log)], skipped=skipped)
    assert [p.mission for p in plots] == [m[0] for _, m in drawn]
    assert len(skipped) == len(missions) - len(drawn)
    assert all("no step logged" in line for line in skipped)
    for plot, (i, (_, steps, phase, ended)) in zip(plots, drawn, strict=True):
        rec = plot.record
        assert plot.info["name"] == f"n{i}" and (plot.segments[0].end is not None) == ended
        assert rec.t.shape == (steps[-1] - steps[0] + 1,)
        logged = np.array(steps) - steps[0]
        assert np.allclose(rec.t[logged], 0.1 * np.array(steps) + phase)
        missing = np.setdiff1d(np.arange(len(rec.t)), logged)
        assert np.isnan(rec.t[missing]).all() and np.isnan(rec.xy[missing]).all()
        assert np.all(rec.xy[logged, 0, 0] == float(i))  # this mission's places only
