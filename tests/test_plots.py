"""The figures a user looks at: the reference visible, every line labelled, the mission named,
and no figure replaced unasked."""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
import pytest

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

    from p3dx.tools.plotting import figure_run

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
    assert "exists: not overwriting it (--force" in capsys.readouterr().err
    assert png.read_bytes() == b"a figure someone keeps"
    assert cli.main(["plot", str(log), "--force"]) == 0
    assert png.read_bytes().startswith(b"\x89PNG")


def test_the_calibration_residuals_say_which_is_u_and_which_omega() -> None:
    import matplotlib.pyplot as plt

    from p3dx import calibration as C
    from p3dx.emulator import Faults
    from p3dx.params import builtin_params
    from p3dx.tools.calibrate import LockstepLink, figure_fit, run_excitation

    builder = C.RecordingBuilder("robot")
    link = LockstepLink(Faults(velocity_noise_mps=0.005), 1, builder)
    link.connect()
    run_excitation(link, "2x2", quick=True, progress=False, on_marker=builder.marker)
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
    from p3dx.fleet_run import axle_start
    from p3dx.params import builtin_params
    from p3dx.paths import fixture
    from p3dx.tools.bench_fleet import RecordingWorld, free_ports, mission_text
    from p3dx.tools.daemon import Daemon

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
