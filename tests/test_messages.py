"""What a user sees when something is wrong (issue 12, "Messages and exit codes").

One rule for every command (p3dx.errors): exit status 2 for bad input or usage (a file, an
option, a URL), 1 for a failure while running; one line on stderr naming what is wrong.
"""

from __future__ import annotations

import logging
import re
import socket
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from p3dx.control.mission import MissionError, load_mission
from p3dx.driver import ConnectError, Robot
from p3dx.driver.urls import UrlError, check_url
from p3dx.emulator import RobotSpec, Server, World
from p3dx.log import LogWriter
from p3dx.mission.report import versus_paper as _versus_paper
from p3dx.paths import fixture
from p3dx.tools import cli

MISSION = fixture("missions", "sim-circle.yaml").read_text()


def _rc_err(capsys: pytest.CaptureFixture[str], argv: list[str]) -> tuple[int, str]:
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return rc, err


# ---- missions


@pytest.mark.parametrize(("field", "typo"), [("radius_m", "raduis_m"),
                                             ("duration_s", "durations_s")])
def test_a_misspelt_required_key_is_named_with_the_key_it_should_be(
        tmp_path: Path, field: str, typo: str) -> None:
    p = tmp_path / "m.yaml"
    p.write_text(MISSION.replace(f"{field}:", f"{typo}:", 1))
    with pytest.raises(MissionError) as info:
        load_mission(p)
    text = str(info.value)
    assert f"{field}: required field is missing" in text
    assert f"unknown field '{typo}'" in text and f"misspelling of '{field}'" in text


def test_a_misspelt_bundled_mission_suggests_names_and_the_list(
        capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["run", "sim-circel"], ["check", "sim-circel"],
                 ["fleet", "start", "sim-circel"]):  # every command that takes a mission name
        rc, err = _rc_err(capsys, argv)
        assert rc == 2, (argv, err)
        assert "sim-circel: no such mission file" in err and "did you mean sim-circle" in err
        assert "p3dx run --list" in err
    assert cli.main(["run", "--list"]) == 0
    listed = capsys.readouterr().out.split("\n")
    assert [line.split()[0] for line in listed if line] == sorted(
        p.stem for p in fixture("missions").glob("*.yaml"))


def test_a_binary_mission_file_is_named(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "photo.yaml"
    p.write_bytes(b"\xda\xff\xd8\x00JFIF")
    rc, err = _rc_err(capsys, ["run", str(p)])
    assert rc == 2 and str(p) in err and "binary" in err


# ---- URLs


@pytest.mark.parametrize(("url", "message"), [
    ("socket://127.0.0.1", "expected socket://HOST:PORT"),
    ("socket://127.0.0.1:99999", "port '99999': expected a number from 1 to 65535"),
    ("socket://127.0.0.1:http", "port 'http'"),
    ("socket://:8101", "expected socket://HOST:PORT"),
    ("tcp://127.0.0.1:8101", "unknown URL scheme 'tcp'"),
    ("socket://127.0.0.1:8101?logging=loud", "logging='loud': expected one of debug, info"),
    ("socket://127.0.0.1:8101?timeout=2", "unknown option 'timeout' after '?'"),
    ("rfc2217://127.0.0.1:8101?timeout=-1", "timeout='-1': expected seconds > 0"),
    (str(Path(__file__)), "is a file, not a serial device"),
    (str(Path(__file__).parent), "is a folder"),
])
def test_bad_urls_are_refused_before_pyserial(url: str, message: str,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(UrlError, match=message):
        check_url(url)
    rc, err = _rc_err(capsys, ["info", url])
    assert rc == 2 and message in err and err.startswith(f"p3dx info: {url}: ")
    assert "NoneType" not in err and "debug|info" not in err


def test_good_urls_pass() -> None:
    for url in ("/dev/ttyUSB0", "socket://10.0.0.5:8101", "socket://localhost:1",
                "rfc2217://host:2217", "loop://", "hwgrep://0403:6001", "/dev/null",
                "socket://10.0.0.5:8101?logging=debug", "rfc2217://h:1?poll_modem&timeout=3"):
        check_url(url)


_HOST = st.from_regex(r"[a-z0-9][a-z0-9.-]{0,20}", fullmatch=True)


@given(host=_HOST, port=st.integers(1, 65535))
def test_every_host_and_port_in_range_is_a_url(host: str, port: int) -> None:
    check_url(f"socket://{host}:{port}")
    check_url(f"rfc2217://{host}:{port}")


@given(host=_HOST, port=st.one_of(st.integers(max_value=0), st.integers(min_value=65536)))
def test_a_port_out_of_range_is_refused_by_number(host: str, port: int) -> None:
    with pytest.raises(UrlError, match=f"port '{port}'"):
        check_url(f"socket://{host}:{port}")


@given(st.text(max_size=40))
def test_any_text_is_either_a_url_or_refused_in_words(text: str) -> None:
    try:
        check_url(text)
    except UrlError as exc:  # nothing else escapes, and the message says what was expected
        assert "expected" in str(exc)


@pytest.mark.parametrize("argv", [
    ["run", "sim-circle", "--robot", "r1=socket://127.0.0.1:8101",
     "--robot", "r2=socket://127.0.0.1", "--robot", "r3=socket://127.0.0.1:8103", "--yes"],
    ["check", "sim-circle", "--robot", "r2=socket://127.0.0.1"],
])
def test_robot_urls_are_checked_before_any_robot_is_opened(
        argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _rc_err(capsys, argv)
    assert rc == 2
    assert err == (f"p3dx {argv[0]}: --robot r2: socket://127.0.0.1: expected "
                   "socket://HOST:PORT (e.g. socket://127.0.0.1:8101)\n")


def test_a_daemon_config_url_is_checked_when_the_config_is_read(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "r1.yaml"
    cfg.write_text(fixture("fleet", "r1.yaml").read_text().replace(
        "url: socket://127.0.0.1:8101", "url: socket://127.0.0.1:99999"))
    rc, err = _rc_err(capsys, ["daemon", str(cfg)])
    assert rc == 2
    assert f"{cfg}: url: socket://127.0.0.1:99999: port '99999'" in err


# ---- connecting


@pytest.fixture
def silent_port() -> Iterator[int]:
    """A TCP listener that accepts and never answers."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    held: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        srv.settimeout(0.1)
        while not stop.is_set():
            try:
                held.append(srv.accept()[0])
            except OSError:
                pass

    th = threading.Thread(target=accept, daemon=True)
    th.start()
    yield srv.getsockname()[1]
    stop.set()
    th.join(1.0)
    for c in held:
        c.close()
    srv.close()


def test_the_sync0_failure_is_said_once(silent_port: int, caplog: pytest.LogCaptureFixture,
                                        capfd: pytest.CaptureFixture[str]) -> None:
    with caplog.at_level(logging.DEBUG, logger="p3dx.driver"), \
            pytest.raises(ConnectError, match="no reply from the robot to SYNC0") as info:
        Robot.connect(f"socket://127.0.0.1:{silent_port}", timeout=5.0, sync_timeout_s=0.05)
    assert str(info.value).count("SYNC0") == 1
    # the exception says it; the log has it below warning level, so that a program with a
    # bare logging setup does not print it a second time
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING and
                "SYNC0" in r.getMessage()]
    assert "SYNC0" not in capfd.readouterr().err


def test_a_robot_held_by_another_client_is_said_at_once(tmp_path: Path) -> None:
    world = World([RobotSpec()])
    with Server(world, tcp_base=0) as server:
        th = threading.Thread(target=server.serve_forever, daemon=True)
        th.start()
        url = f"socket://127.0.0.1:{server.endpoints[0].tcp[1]}"  # type: ignore[index]
        try:
            with Robot.connect(url, timeout=5.0) as first:
                assert first.connected
                with pytest.raises(ConnectError, match="another client may hold the robot"):
                    Robot.connect(url, timeout=12.0)
                # the message says so (not "no connection within 12 s": the timeout's)
                assert first.connected  # and the first client was not disturbed
        finally:
            server.stop()
            th.join(2.0)


# ---- output paths, checked before anything starts


@pytest.mark.parametrize(("argv", "message"), [
    (["run", "--plot", "{tmp}/no/such/dir/run.png"], "--plot {tmp}/no/such/dir/run.png: the "
                                                     "folder {tmp}/no/such/dir does not exist"),
    (["run", "--log", "{tmp}"], "--log {tmp}: is a folder"),
    (["calibrate", "--emulated", "--out", "{tmp}/nope/robot.yaml"], "--out {tmp}/nope/robot."),
    (["plot", "{tmp}/x.mcap", "--out", "{tmp}/nope/x.png"], "--out {tmp}/nope/x.png"),
    (["calibrate", "--emulated", "--log", "{tmp}/nope/cal.mcap"], "--log {tmp}/nope/cal.mcap"),
    (["emulate", "--loop-stats", "{tmp}/nope/loop.json"], "--loop-stats {tmp}/nope/loop.json"),
])
def test_output_paths_are_checked_before_starting(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str],
        message: str) -> None:
    rc = cli.main([a.format(tmp=tmp_path) for a in argv])
    out, err = capsys.readouterr()
    assert rc == 2 and err.startswith(f"p3dx {argv[0]}: {message.format(tmp=tmp_path)}"), err
    assert err.count("\n") == 1  # only the refusal: no run's progress, nothing ran
    assert out == "" and list(tmp_path.iterdir()) == []  # no table, no file written


# ---- one exit-code rule


def test_exit_codes_follow_one_rule(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                    silent_port: int) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    refused = socket.socket()
    refused.bind(("127.0.0.1", 0))
    closed_port = refused.getsockname()[1]
    refused.close()  # nothing listens there now
    bad_input = [
        ["run", str(tmp_path / "missing.yaml")],
        ["run", "--params", str(tmp_path / "missing.yaml")],
        ["run", "--duration", "-1"],
        ["decode", str(junk)],
        ["decode", str(tmp_path / "missing.mcap")],
        ["calibrate", "--log", str(junk)],
        ["daemon", str(tmp_path / "missing.yaml")],
        ["emulate", "--world", str(tmp_path / "missing.yaml")],
        ["info", "socket://127.0.0.1"],
        ["fleet", "start", str(tmp_path / "missing.yaml")],
        ["plot", str(junk)],
        ["check", str(tmp_path / "missing.yaml")],
        ["teleop", "tcp://127.0.0.1:8101"],
    ]
    for argv in bad_input:
        rc, err = _rc_err(capsys, argv)
        assert rc == 2, (argv, rc, err)
        assert err.count("\n") == 1 and err.startswith(f"p3dx {argv[0]}: "), (argv, err)
    # a robot that is not there is a failure while running, whichever command meets it
    gone = f"socket://127.0.0.1:{closed_port}"
    refused = "connection refused (nothing listens there)"
    failures = [
        (["info", gone, "--timeout", "2"], refused),
        (["calibrate", gone, "--timeout", "2", "--log", str(tmp_path / "cal.mcap")], refused),
        (["check", "sim-circle", "--robot", f"r1={gone}"], refused),
        (["run", "sim-circle", "--yes", "--duration", "1", "--robot", f"r1={gone}",
          "--robot", f"r2={gone}", "--robot", f"r3={gone}"], refused),
        (["info", "/dev/null"], "/dev/null: not a serial port"),
    ]
    for argv, words in failures:
        rc, err = _rc_err(capsys, argv)
        assert rc == 1, (argv, rc, err)
        assert err.splitlines()[-1].startswith(f"p3dx {argv[0]}: "), (argv, err)
        assert words in err, (argv, err)


# ---- decode


def test_decode_says_an_mcap_is_truncated(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    with LogWriter(path, chunk_interval_s=1e-6) as w:
        for i in range(50):
            w.raw("r1", "rx", float(i), b"\xfa\xfb\x03\x32\x00\x32")
    whole = path.read_bytes()
    assert cli.main(["decode", str(path)]) == 0
    assert "truncated" not in capsys.readouterr().err
    path.write_bytes(whole[: len(whole) * 2 // 3])
    assert cli.main(["decode", str(path)]) == 0
    out = capsys.readouterr()
    assert "run.mcap: truncated MCAP" in out.err
    assert out.out.count("\n") > 0  # what was complete is still decoded


# ---- the comparison with the paper


@pytest.mark.parametrize(("ss", "words"), [
    (10.0, ", 7 times smaller"), (40.0, ", 43 % smaller"), (70.0, ", the same as the paper's"),
    (140.0, ", 2.0 times the paper's: not better"), (700.0, ", 10.0 times the paper's"),
    (None, ""),
])
def test_the_paper_comparison_reads_right_for_every_ratio(ss: float | None, words: str) -> None:
    text = _versus_paper(70.0, ss)
    assert text.startswith(words)
    assert "0 times smaller" not in text and "1 times smaller" not in text


# ---- issue 22: what a new user still tripped on


@pytest.mark.parametrize("argv", [
    ["run", "--log", "{f}"],
    ["run", "--plot", "{f}"],
    ["calibrate", "--emulated", "--out", "{f}"],
    ["calibrate", "--emulated", "--plot", "{f}"],
    ["calibrate", "--emulated", "--log", "{f}"],
    ["emulate", "--loop-stats", "{f}"],
    ["plot", "{f}", "--out", "{f}"],
])
def test_an_existing_output_file_is_refused_before_anything_runs(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        argv: list[str]) -> None:
    monkeypatch.chdir(tmp_path)  # calibrate's default --out, robot.yaml, is made here
    f = tmp_path / "earlier.out"
    f.write_bytes(b"an earlier run's file")
    rc = cli.main([a.format(f=f) for a in argv])
    out, err = capsys.readouterr()
    option = argv[len(argv) - 1 - argv[::-1].index("{f}") - 1]  # the option before the file
    assert rc == 2 and err == (f"p3dx {argv[0]}: {option} {f}: the file exists; not replacing "
                               "it (--overwrite replaces it)\n"), err
    assert out == "" and f.read_bytes() == b"an earlier run's file"
    assert sorted(tmp_path.iterdir()) == [f]


def test_overwrite_replaces_an_existing_output(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "run.mcap"
    f.write_bytes(b"an earlier run's file")
    assert cli.main(["run", "--duration", "1", "--log", str(f), "--overwrite", "--json"]) == 0
    assert f.read_bytes()[:8] != b"an earlie"


@pytest.mark.parametrize(("argv", "words"), [
    (["run", "--log", "/sys/x.mcap"], "--log /sys/x.mcap: cannot create this file"),
    (["plot", "{tmp}/a.mcap", "--out", "/proc/x.png"], "--out /proc/x.png: cannot create this "
                                                       "file"),
    (["run", "--log", "{tmp}/a.mcap/x.mcap"], "--log {tmp}/a.mcap/x.mcap: {tmp}/a.mcap is a "
                                              "file, not a folder"),
    (["run", "--log", "{tmp}/a.mcap/deeper/x.mcap"],
     "--log {tmp}/a.mcap/deeper/x.mcap: {tmp}/a.mcap is a file"),
])
def test_an_output_path_that_cannot_be_made_is_one_line_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str],
        words: str) -> None:
    (tmp_path / "a.mcap").write_bytes(b"x")
    rc, err = _rc_err(capsys, [a.format(tmp=tmp_path) for a in argv])
    assert rc == 2 and err.startswith(f"p3dx {argv[0]}: {words.format(tmp=tmp_path)}"), err
    assert err.count("\n") == 1 and "Errno" not in err


def test_a_run_too_short_for_a_steady_state_says_so_and_compares_nothing(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["run", "exp-line", "--duration", "5"]) == 0
    out = capsys.readouterr().out
    assert "no steady state in this run (5 s: the start-up alone is 15 s" in out
    assert "ss max" not in out and "not compared: no steady state here" in out
    assert "times the paper's" not in out and "smaller" not in out
    assert cli.main(["run", "exp-line", "--duration", "20"]) == 0  # one with a steady state
    out = capsys.readouterr().out
    assert "no steady state" not in out and "ss max" in out and "times smaller" in out


def test_every_robot_device_is_checked_before_the_placement_is_shown(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["run", "sim-circle", "--robot", f"r1={tmp_path}/ttyUSB0",
            "--robot", f"r2={tmp_path}/ttyUSB1", "--robot", "r3=localhost:8103"]
    rc, err = _rc_err(capsys, argv)
    assert rc == 1 and err.count("\n") == 1, err  # one line, before any question
    assert "Place each" not in err and "Start?" not in err and "terminal" not in err
    for name, device in (("r1", f"{tmp_path}/ttyUSB0"), ("r2", f"{tmp_path}/ttyUSB1")):
        assert f"--robot {name}: {device}: no such device" in err
    # HOST:PORT without its scheme: the hint says which scheme
    assert "--robot r3: localhost:8103: no such device; a robot on the network is " \
           "socket://localhost:8103" in err
    assert list(tmp_path.iterdir()) == []


def test_a_host_and_port_without_a_scheme_is_hinted(capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _rc_err(capsys, ["info", "localhost:8101"])
    assert rc == 1 and "localhost:8101: no such device; a robot on the network is " \
                       "socket://localhost:8101" in err, err


@pytest.mark.parametrize(("argv", "module", "extra", "what"), [
    (["fleet", "demo"], "zenoh", "fleet", "this command"),
    (["fleet", "status", "--once"], "zenoh", "fleet", "this command"),
    (["fleet", "keys", "keys", "--robots", "r1"], "cryptography", "fleet", "this command"),
    (["daemon", "r1.yaml"], "zenoh", "fleet", "this command"),
    (["plot", "run.mcap"], "matplotlib", "plot", "this command"),
    (["run", "--plot", "run.png"], "matplotlib", "plot", "--plot"),
    (["calibrate", "--emulated", "--plot", "fit.png"], "matplotlib", "plot", "--plot"),
    (["ros2", "socket://127.0.0.1:8101"], "cyclonedds", "ros2", "this command"),
    (["run", "--realtime", "--ros2"], "cyclonedds", "ros2", "--ros2"),
])
def test_a_missing_extra_is_named_the_same_way_before_anything_is_made(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        argv: list[str], module: str, extra: str, what: str) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, module, None)  # as if not installed: import fails
    rc, err = _rc_err(capsys, argv)
    assert rc == 2 and err == (f"p3dx {argv[0]}: {what} needs the '{extra}' extra ({module} "
                               f"is not installed): pip install 'p3dx-bridge[{extra}]' (in a "
                               f"clone: pip install -e '.[{extra}]')\n"), err
    assert list(tmp_path.iterdir()) == []  # no fleet-demo/, no robot.yaml, no log


CIRCLE = "- circle: {radius_m: 5.0, speed_mps: 0.2625, turns: 1, direction: ccw}"


@pytest.mark.parametrize(("old", "new", "field", "expected"), [
    (CIRCLE, "- polyline: {points_m: [[0, 0], [.nan, 1]], speed_mps: 0.3}",
     "reference.segments[0].polyline.points_m[1]", "numbers within"),
    (CIRCLE, "- polyline: {points_m: [[0, 0], [5, .inf]], speed_mps: 0.3}",
     "reference.segments[0].polyline.points_m[1]", "numbers within"),
    (CIRCLE, "- circle: {radius_m: 5.0, speed_mps: 1.0e308, turns: 1}",
     "reference.segments[0].circle.speed_mps", "expected a number <= 10"),
    ("controller:", "emulator: {theta_scale: [[.inf, 1, 1, 1, 1, 1], [1, 1, 1, 1, 1, 1], "
     "[1, 1, 1, 1, 1, 1]]}\ncontroller:", "emulator.theta_scale[0]", "6 finite factors > 0"),
])
@pytest.mark.parametrize("command", ["run", "check"])
def test_a_number_no_mission_can_use_names_the_file_and_field_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], old: str, new: str, field: str,
        expected: str, command: str) -> None:
    path = tmp_path / "mine.yaml"
    assert old in MISSION
    path.write_text(MISSION.replace(old, new))
    rc, err = _rc_err(capsys, [command, str(path)])
    assert rc == 2 and err.startswith(f"p3dx {command}: {path}: {field}: ") and expected in err, err
    assert err.count("\n") == 1


@pytest.mark.parametrize("command", ["decode", "plot"])
def test_an_empty_file_is_said_to_be_empty(tmp_path: Path, command: str,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    path.write_bytes(b"")
    rc, err = _rc_err(capsys, [command, str(path)])
    assert rc == 2 and err == f"p3dx {command}: {path}: empty file (0 bytes): nothing was " \
                              "logged in it\n", err


def test_keys_made_inside_a_git_checkout_keep_the_private_keys_out_of_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import shutil
    import subprocess

    pytest.importorskip("cryptography")
    git = shutil.which("git")
    if git is None:
        pytest.skip("no git on this machine")
    subprocess.run([git, "init", "-q", str(tmp_path)], check=True)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["fleet", "keys", "keys", "--robots", "r1", "--operators", "op"]) == 0
    listed = subprocess.run([git, "status", "--porcelain", "--untracked-files=all"],
                            capture_output=True, text=True, check=True).stdout
    assert "keys/ca.pem" in listed and "keys/r1.pem" in listed  # certificates may be shared
    assert ".key" not in listed.replace(".gitignore", ""), listed  # private keys may not


@pytest.mark.parametrize("action", [["status", "--once"], ["estop"], ["stop"]])
def test_a_fleet_with_no_robot_is_a_p3dx_fleet_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], action: list[str]) -> None:
    pytest.importorskip("zenoh")
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens there: no robot will be seen
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text(f"fleet: lonely\nzenoh: {{connect: [tcp/127.0.0.1:{port}]}}\n")
    rc, err = _rc_err(capsys, ["fleet", "--config", str(fleet), *action, "--timeout", "0.5"])
    assert rc == 1 and err.startswith(f"p3dx fleet: {action[0]}: no robot of fleet lonely "
                                      "seen"), err


def test_checks_table_fits_80_columns_and_says_what_its_accelerations_are(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["check", "exp-right-angle"]) == 0
    out = capsys.readouterr().out
    assert max(len(line) for line in out.splitlines()) <= 80, out
    # straight lines at one speed, starts and stops left out: the zeros are explained
    rows = [line.split() for line in out.splitlines() if re.match(r"  r\d ", line)]
    assert rows and all(float(row[6]) == 0.0 for row in rows)
    assert "accelerations while the reference moves: 0.00 is a constant\n  speed" in out


def test_calibrate_says_how_far_each_theta_is_from_nominal(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "fit.yaml"
    assert cli.main(["calibrate", "--emulated", "--theta-scale", "1.1,0.9,1,1,1.2,1",
                     "--noise", "0", "--out", str(out), "--quiet"]) == 0
    table = capsys.readouterr().out
    assert "vs nominal" in table.splitlines()[1]
    rows = {line.split()[0]: line.split()[4] for line in table.splitlines()
            if line.startswith("  theta")}
    # the emulated robot's theta is the nominal one scaled: the column says by how much
    assert float(rows["theta1"].rstrip("%")) == pytest.approx(10.0, abs=1.0)
    assert float(rows["theta2"].rstrip("%")) == pytest.approx(-10.0, abs=1.0)
    assert float(rows["theta5"].rstrip("%")) == pytest.approx(20.0, abs=10.0)
