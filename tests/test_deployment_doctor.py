"""`p3dx doctor`'s checks (`p3dx.doctor`) and systemd's notification (`p3dx.systemd`) on real
files, sockets and a pseudo-terminal of this computer: each finding says what is wrong and
how to fix it; the notification reaches a real datagram socket."""

from __future__ import annotations

import os
import pty
import socket
import threading
import time
from pathlib import Path

import pytest
import yaml

from p3dx import doctor as D
from p3dx import systemd
from p3dx.tools.cli import main


def _levels(findings: list[D.Finding]) -> list[str]:
    return [f.level for f in findings]


def test_a_pty_is_a_serial_device_this_user_may_use(tmp_path: Path) -> None:
    master, slave = pty.openpty()
    try:
        name = os.ttyname(slave)
        link = tmp_path / "p3dx-robot"
        link.symlink_to(name)
        (f,) = D.check_serial(str(link))
        assert f.level == "ok" and str(link) in f.text and name in f.text
        # A user without access: told what to change (a pty is its owner's alone) ...
        def no(path: str, mode: int) -> bool:
            return False

        (f,) = D.check_serial(str(link), access=no)
        assert f.level == "FAIL" and 'MODE="0660"' in (f.fix or "")
        # ... or which group to join, once the group may read and write it.
        os.chmod(name, 0o660)
        (f,) = D.check_serial(str(link), access=no)
        assert f.level == "FAIL" and "usermod -aG" in (f.fix or "")
    finally:
        os.close(master)
        os.close(slave)


def test_serial_problems_are_named_with_their_fix(tmp_path: Path) -> None:
    (f,) = D.check_serial(str(tmp_path / "nothing"))
    assert f.level == "FAIL" and "does not exist" in f.text and "udev" in f.fix
    plain = tmp_path / "ttyUSB0"
    plain.write_text("")
    (f,) = D.check_serial(str(plain))
    assert f.level == "FAIL" and "not a character device" in f.text
    assert _levels(list(D.check_serial("socket://127.0.0.1:8101"))) == ["skip"]


@pytest.mark.parametrize("timer, level", [("16\n", "FAIL"), ("1\n", "ok")])
def test_the_adapters_latency_timer(tmp_path: Path, timer: str, level: str) -> None:
    dev = tmp_path / "dev" / "ttyUSB0"
    dev.parent.mkdir()
    dev.write_text("")
    sys_root = tmp_path / "sys"
    timer_file = sys_root / "class" / "tty" / "ttyUSB0" / "device" / "latency_timer"
    timer_file.parent.mkdir(parents=True)
    timer_file.write_text(timer)
    (f,) = D.check_latency(str(dev), sys_root)
    assert f.level == level, f
    if level == "FAIL":
        assert "16 ms" in f.text and "latency_timer" in f.fix
    (f,) = D.check_latency(str(dev), tmp_path / "nosys")  # not an FTDI adapter
    assert f.level == "ok" and "no latency timer" in f.text


def _config(tmp_path: Path, **fields: object) -> Path:
    data = {"fleet": "lab", "robot": "r1", "url": "socket://127.0.0.1:8101",
            "zenoh": {"listen": ["tcp/127.0.0.1:7447"]}}
    data.update(fields)
    p = tmp_path / "r1.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_certificates_valid_expiring_and_broken(tmp_path: Path) -> None:
    from p3dx.fleet import load_daemon_config

    keys = tmp_path / "keys"
    assert main(["fleet", "keys", str(keys), "--robots", "r1", "--operators", "alice",
                 "--days", "10"]) == 0
    sec = {"ca": "keys/ca.pem", "certificate": "keys/r1.pem", "private_key": "keys/r1.key",
           "robots": ["r1"], "operators": ["alice"]}
    cfg = load_daemon_config(_config(tmp_path, security=sec,
                                     zenoh={"listen": ["tls/127.0.0.1:7447"]}))
    (f,) = D.check_certificates(cfg)
    assert f.level == "warn" and "expires in" in f.text and "--force" in f.fix
    # the key made readable by others after the config was read
    os.chmod(keys / "r1.key", 0o644)
    (f,) = D.check_certificates(cfg)
    assert f.level == "FAIL"


def test_endpoints_reached_or_not(tmp_path: Path) -> None:
    from p3dx.fleet import load_daemon_config

    with socket.create_server(("127.0.0.1", 0)) as server:
        port = server.getsockname()[1]
        closed = socket.create_server(("127.0.0.1", 0))
        dead = closed.getsockname()[1]
        closed.close()
        cfg = load_daemon_config(_config(tmp_path, zenoh={
            "listen": ["tcp/127.0.0.1:7447"],
            "connect": [f"tcp/127.0.0.1:{port}", f"tcp/127.0.0.1:{dead}"]}))
        found = list(D.check_endpoints(cfg, timeout_s=1.0))
    assert _levels(found) == ["ok", "ok", "FAIL"], found
    assert "reached" in found[1].text and "daemon running" in found[2].fix


def test_clock_offsets_within_and_beyond_the_tolerance() -> None:
    own = {"r1": {"r2": (0.002, 0.001), "r3": (1.6, 0.002)}}
    found = D.clock_findings("r1", own, 1.0)
    assert _levels(found) == ["ok", "FAIL"] and "NTP" in (found[1].fix or "") \
        or "ntp" in (found[1].fix or "")
    # no daemon of its own: as its peers measured it
    peers = {"r2": {"r1": (-0.25, 0.001)}}
    (f,) = D.clock_findings("r1", peers, 1.0)
    assert f.level == "ok" and "r2's clock is +0.250 s" in f.text
    (f,) = D.clock_findings("r1", {}, 1.0)
    assert f.level == "warn"


def test_the_doctor_command_exits_1_on_a_problem(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["doctor", str(_config(tmp_path)), "--no-clock"]) == 0
    assert "all checks passed" in capsys.readouterr().out
    cfg = _config(tmp_path, url=str(tmp_path / "ttyUSB9"))
    assert main(["doctor", str(cfg), "--no-clock"]) == 1
    out = capsys.readouterr().out
    assert "FAIL  serial:" in out and "fix:" in out and "1 problem(s) found" in out


# ---------------------------------------------------------------------------------------------
# systemd's notification


def test_notify_reaches_the_socket_and_the_watchdog_pings(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2.0)
    try:
        assert systemd.notify("READY=1", {"NOTIFY_SOCKET": str(path)})
        assert sock.recv(100) == b"READY=1"
        assert not systemd.notify("READY=1", {})  # not under systemd: nothing
        assert not systemd.notify("READY=1", {"NOTIFY_SOCKET": str(tmp_path / "none")})
        env = {"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "400000"}
        assert systemd.watchdog_interval(env) == 0.2
        assert systemd.watchdog_interval({**env, "WATCHDOG_PID": "1"}) is None
        assert systemd.watchdog_interval({"WATCHDOG_USEC": "x"}) is None
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        stop = threading.Event()
        t = time.monotonic()
        systemd.serve(stop, duration_s=0.7)
        assert 0.6 < time.monotonic() - t < 1.5
        pings = []
        sock.settimeout(0.1)
        while True:
            try:
                pings.append(sock.recv(100))
            except TimeoutError:
                break
        assert pings.count(b"WATCHDOG=1") >= 3, pings
        # unhealthy: no ping (systemd restarts the service)
        systemd.serve(stop, duration_s=0.5, healthy=lambda: False)
        with pytest.raises(TimeoutError):
            sock.recv(100)
    finally:
        sock.close()
