"""Is this robot computer set up for its daemon? The checks of ``p3dx doctor CONFIG.yaml``.

Each check gives `Finding` lines: what it looked at, ``ok``/``warn``/``FAIL``/``skip``, and for
anything wrong how to put it right (the steps of docs/deployment.md). In order: the config;
the robot's serial device (there, a character device, read/write for this user: the dialout
group; the udev rule's stable name); the USB adapter's latency timer (FTDI: 1 ms, not its
16 ms default, which puts up to 32 ms into every control cycle); the certificates (signed by
the fleet CA, valid now and for how long, the key private); each configured endpoint reached
(TCP, within 2 s); and this computer's clock against its peers' as the fleet's daemons
measure it on the bus (`p3dx.fleet.clock`).

The checks read files and open sockets; they change nothing.
"""

from __future__ import annotations

import grp
import os
import pwd
import socket
import stat
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: a certificate valid for fewer days than this is a warning
CERT_WARN_DAYS = 30.0
#: a TCP connection to an endpoint must be accepted within this (s)
CONNECT_TIMEOUT_S = 2.0
#: how long the clock check listens to the fleet's clock messages (s)
CLOCK_LISTEN_S = 2.5


@dataclass(frozen=True)
class Finding:
    check: str
    level: str  # ok, warn, FAIL, skip
    text: str
    fix: str | None = None

    def lines(self) -> list[str]:
        out = [f"{self.level:<5} {self.check}: {self.text}"]
        if self.fix:
            out.append(f"      fix: {self.fix}")
        return out


def _user() -> str:
    try:
        return pwd.getpwuid(os.geteuid()).pw_name
    except KeyError:
        return str(os.geteuid())


def _in_group(gid: int) -> bool:
    return gid == os.getegid() or gid in os.getgroups()


def _group_name(gid: int) -> str:
    try:
        return grp.getgrgid(gid).gr_name
    except KeyError:
        return str(gid)


def serial_device(url: str) -> Path | None:
    """The device path of a robot URL that names one (``/dev/...``); None otherwise."""
    return Path(url) if url.startswith("/") else None


def check_serial(url: str, access: Callable[[str, int], bool] = os.access) -> Iterator[Finding]:
    dev = serial_device(url)
    if dev is None:
        yield Finding("serial", "skip", f"{url} is not a serial device (an emulator, a "
                                        "network adapter): nothing to check here")
        return
    if not dev.exists():
        yield Finding("serial", "FAIL", f"{dev} does not exist",
                      "plug the robot's USB serial adapter in; with the udev rule of "
                      "docs/deployment.md it appears as /dev/p3dx-robot (check its serial "
                      "number: udevadm info --attribute-walk /dev/ttyUSB0 | grep serial)")
        return
    real = dev.resolve()
    st = dev.stat()
    via = f" (-> {real})" if real != dev else ""
    if not stat.S_ISCHR(st.st_mode):
        yield Finding("serial", "FAIL", f"{dev}{via} is not a character device",
                      "the url must name the adapter's tty (/dev/ttyUSB0, /dev/p3dx-robot)")
        return
    group = _group_name(st.st_gid)
    if access(str(dev), os.R_OK | os.W_OK):
        yield Finding("serial", "ok", f"{dev}{via}: read/write for {_user()} "
                                      f"(group {group}, mode {stat.filemode(st.st_mode)})")
    else:
        fix = (f"add {_user()} to group {group}: sudo usermod -aG {group} {_user()} (then "
               "log in again; a systemd unit: SupplementaryGroups=" + group + ")")
        if not st.st_mode & stat.S_IRWXG:
            fix = (f"the device's group has no access (mode {stat.filemode(st.st_mode)}): "
                   'the udev rule sets GROUP="dialout", MODE="0660"')
        yield Finding("serial", "FAIL", f"{dev}{via}: {_user()} may not read and write it "
                                        f"(owner {st.st_uid}, group {group}, mode "
                                        f"{stat.filemode(st.st_mode)})", fix)
    if real.name.startswith("ttyUSB") and dev == real:
        yield Finding("serial", "warn", f"{dev} is the kernel's name, which changes with the "
                                        "order adapters are plugged in",
                      "name the adapter by its serial number: the udev rule of "
                      "docs/deployment.md (SYMLINK+=\"p3dx-robot\")")


def latency_timer_path(url: str, sys_root: Path = Path("/sys")) -> Path | None:
    dev = serial_device(url)
    if dev is None or not dev.exists():
        return None
    return sys_root / "class" / "tty" / dev.resolve().name / "device" / "latency_timer"


def check_latency(url: str, sys_root: Path = Path("/sys")) -> Iterator[Finding]:
    path = latency_timer_path(url, sys_root)
    if path is None:
        yield Finding("low latency", "skip", f"{url}: no serial device to check")
        return
    if not path.exists():
        yield Finding("low latency", "ok", f"{url}: no latency timer (not an FTDI adapter; "
                                           "nothing holds bytes back)")
        return
    try:
        ms = int(path.read_text().strip())
    except (OSError, ValueError) as exc:
        yield Finding("low latency", "warn", f"{path}: unreadable ({exc})")
        return
    if ms <= 1:
        yield Finding("low latency", "ok", f"{url}: the adapter's latency timer is {ms} ms")
    else:
        yield Finding("low latency", "FAIL",
                      f"{url}: the adapter's latency timer is {ms} ms: each SIP and each "
                      f"command may wait up to {ms} ms in it (the control loop loses up to "
                      f"{2 * ms} ms a cycle)",
                      f"echo 1 | sudo tee {path}; for good, the udev rule of "
                      'docs/deployment.md (ATTR{latency_timer}="1")')


def check_certificates(cfg: Any, now: float | None = None) -> Iterator[Finding]:
    sec = cfg.bus.security
    if sec is None:
        yield Finding("certificates", "skip", "no security section (a loopback-only fleet)")
        return
    from p3dx.fleet.security import SecurityError, check_identity

    try:
        name = check_identity(sec.ca, sec.certificate, sec.private_key, cfg.source)
    except SecurityError as exc:
        yield Finding("certificates", "FAIL", str(exc),
                      "make the robot's certificate again on the computer that keeps the "
                      "fleet CA: p3dx fleet keys KEYS --robots NAME --force, and copy it")
        return
    days = sec.expires_in_days()
    text = (f"{sec.certificate}: {name}'s, signed by the fleet CA ({sec.ca}), key "
            f"{sec.private_key} private")
    if days is not None and days < CERT_WARN_DAYS:
        yield Finding("certificates", "warn", f"{text}; expires in {days:.0f} days",
                      "p3dx fleet keys KEYS --robots NAME --force (a new certificate of the "
                      "same CA), then restart the daemon")
    else:
        until = f"; valid until {sec.expires:%Y-%m-%d}" if sec.expires else ""
        yield Finding("certificates", "ok", text + until)


def _host_port(endpoint: str) -> tuple[str, int] | None:
    proto, _, rest = endpoint.partition("/")
    if proto not in ("tcp", "tls"):
        return None
    rest = rest.split("#", 1)[0].split("?", 1)[0]
    host, _, port = rest.rpartition(":")
    if not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def check_endpoints(cfg: Any, timeout_s: float = CONNECT_TIMEOUT_S) -> Iterator[Finding]:
    for ep in cfg.bus.listen:
        hp = _host_port(ep)
        if hp is None:
            continue
        try:
            with socket.socket(socket.AF_INET6 if ":" in hp[0] else socket.AF_INET) as s:
                s.bind((hp[0], 0))
            yield Finding("endpoints", "ok", f"listen {ep}: {hp[0]} is this computer's")
        except OSError as exc:
            yield Finding("endpoints", "FAIL", f"listen {ep}: {hp[0]} is not an address of "
                                               f"this computer ({exc.strerror})",
                          "put this computer's own address in zenoh.listen (ip -brief addr)")
    if not cfg.bus.connect:
        yield Finding("endpoints", "ok", "connects to nobody (the others connect to it)")
    for ep in cfg.bus.connect:
        hp = _host_port(ep)
        if hp is None:
            yield Finding("endpoints", "skip", f"connect {ep}: not a TCP endpoint")
            continue
        started = time.monotonic()
        try:
            with socket.create_connection(hp, timeout=timeout_s):
                pass
            ms = (time.monotonic() - started) * 1000
            yield Finding("endpoints", "ok", f"connect {ep}: reached in {ms:.0f} ms")
        except OSError as exc:
            why = "no answer" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
            yield Finding("endpoints", "FAIL", f"connect {ep}: {why} within {timeout_s:g} s",
                          "is that computer on and its daemon running (systemctl status "
                          "p3dx-daemon there)? the address right? a firewall in the way "
                          f"(TCP {hp[1]} must be open there)?")


def clock_findings(me: str, heard: dict[str, dict[str, tuple[float, float]]],
                   tolerance_s: float) -> list[Finding]:
    """From the clock messages heard (sender -> its estimates of its peers): this
    computer's offset to each peer, as its own daemon measured it, else as the peers did."""
    own = heard.get(me)
    offsets: dict[str, tuple[float, float]] = dict(own or {})
    if not offsets:
        offsets = {p: (-est[me][0], est[me][1]) for p, est in heard.items()
                   if p != me and me in est}
    if not offsets:
        return [Finding("clock", "warn", "no daemon of the fleet measured this computer's clock "
                                         "(none heard within "
                                         f"{CLOCK_LISTEN_S:g} s)",
                        "start the daemons (systemctl start p3dx-daemon), then run this again")]
    out = []
    for peer, (off, unc) in sorted(offsets.items()):
        text = f"{peer}'s clock is {off:+.3f} s (±{unc * 1000:.0f} ms) off this one's"
        if abs(off) - unc > tolerance_s:
            out.append(Finding("clock", "FAIL", text + f": beyond the {tolerance_s:g} s the "
                                                       "fleet tolerates (starts are refused)",
                               "synchronise the clocks: timedatectl set-ntp true (or chrony "
                               "with the lab's time server) on every computer"))
        else:
            out.append(Finding("clock", "ok", text))
    return out


def check_clock(cfg: Any, listen_s: float = CLOCK_LISTEN_S) -> Iterator[Finding]:
    """The fleet's clock messages, heard with this robot's own identity for a moment."""
    import dataclasses
    import threading

    from p3dx.fleet import Bus
    from p3dx.fleet.clock import decode_clock
    from p3dx.fleet.messages import MessageError, robot_of_key

    heard: dict[str, dict[str, tuple[float, float]]] = {}
    lock = threading.Lock()

    def on_clock(payload: bytes, key: str, t_rx: float) -> None:
        try:
            msg = decode_clock(payload)
        except MessageError:
            return
        if msg.sender == robot_of_key(key):
            with lock:
                heard[msg.sender] = dict(msg.offsets)

    # Its own daemon listens on the config's endpoints: connect to them instead.
    bus_cfg = dataclasses.replace(cfg.bus, listen=(),
                                  connect=tuple(cfg.bus.listen) + tuple(cfg.bus.connect))
    try:
        bus = Bus(cfg.fleet, bus_cfg)
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError
        yield Finding("clock", "FAIL", f"cannot join the fleet's bus: {exc}")
        return
    try:
        bus.subscribe(f"p3dx/{cfg.fleet}/*/clock", on_clock)
        time.sleep(listen_s)
        with lock:
            got = dict(heard)
    finally:
        closing = threading.Thread(target=bus.close, daemon=True)
        closing.start()
        closing.join(0.5)
    yield from clock_findings(cfg.robot, got, cfg.max_clock_offset_s)


def run_checks(config: str | Path, clock: bool = True) -> list[Finding]:
    from p3dx.fleet import ConfigError, load_daemon_config

    try:
        cfg = load_daemon_config(config)
    except ConfigError as exc:
        return [Finding("config", "FAIL", str(exc), "see the fields documented in "
                                                    "fixtures/fleet/r1.yaml")]
    out = [Finding("config", "ok", f"{cfg.source}: robot {cfg.robot} of fleet {cfg.fleet}, "
                                   f"robot at {cfg.url}")]
    out += check_serial(cfg.url)
    out += check_latency(cfg.url)
    out += check_certificates(cfg)
    out += check_endpoints(cfg)
    if clock:
        out += check_clock(cfg)
    return out
