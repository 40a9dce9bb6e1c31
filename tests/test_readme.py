"""The README and the docs pages as a tested contract: every command of their ```sh and
```python blocks runs.

Pages are the README, then every ``docs/*.md`` in name order; a page's blocks are run in its
order in one test, each command in a shell (bash, ``set -o pipefail``) in one scratch
directory shared by the blocks (so a later block may use a file an earlier one wrote, on
whichever worker the test runs), with ``fixtures`` linked into it (commands are written for
the top of a clone) and this interpreter's ``bin`` first on PATH (``p3dx`` and ``python`` are
the installed ones). Indented blocks are synopses and ```text / ```yaml blocks are not run.
Each command is run verbatim except for these rules, which are all a README command may need
to run on a laptop:

1. ``pip install …`` and ``pytest …`` parts of a command are dropped: the test runs inside the
   environment CI installed with the Quick start's own commands, and pytest would recurse.
2. Real robots are emulated: ``/dev/ttyUSB<n>`` and ``socket://HOST:<8101+n>`` become robot n
   of an emulator on free local ports (the block's own ``p3dx emulate`` if it has one, moved
   to those ports; else one the test starts for the block).
3. Durations are shortened: ``p3dx run`` gets ``--duration`` of at most 15 s in lock-step and
   3 s on robots or in real time (any longer one given is replaced).
4. An operator is scripted: ``p3dx run`` on robots gets a terminal on which ``y`` is typed (its
   start confirmation); ``p3dx teleop`` gets a terminal on which a few keys are typed, then Esc.
5. Programs that serve until stopped (``p3dx emulate``, ``daemon``, ``ros2``, or any command
   ending in ``&``) start in the background; the test waits until they are up (``emulate``
   prints ``ready``, ``ros2`` its "served as node" line, within 30 s; the others must still be
   running after 2 s), ``kill %N`` stops the N-th of the block with SIGTERM, and those left
   at the block's end get SIGINT. Each must then exit cleanly (status 0, or 128 + the
   signal) without a traceback.

A command fails the test when it exits non-zero, prints a traceback, or takes more than 60 s.
Sections other engineers add are picked up automatically, as they are written.
"""

from __future__ import annotations

import contextlib
import os
import re
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from p3dx.control.mission import load_mission
from p3dx.paths import fixture

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
BIN = str(Path(sys.executable).parent)
COMMAND_TIMEOUT_S = 60.0
LOCKSTEP_DURATION_S = 15.0
REALTIME_DURATION_S = 3.0
SERVICES = ("p3dx emulate", "p3dx daemon", "p3dx ros2")
#: what a service prints on stdout once it is up (emulate: its endpoints, then "ready")
READY_MARKERS = {"p3dx emulate": (b"\nready\n",),
                 "p3dx ros2": (b" served as node ", b'"ready": true')}
SERVICE_UP_S = 30.0
# This engineer's port range (24000-24999): the emulators' base ports are picked in it.
PORT_RANGE = (24000, 24999)


# ---------------------------------------------------------------------------------------------
# Reading the README


@dataclass
class Block:
    lang: str
    line: int  # page line of the block's first line of code
    code: list[tuple[int, str]]  # (page line, text)
    page: str = "README.md"  # the page, relative to the top of the clone

    @property
    def id(self) -> str:
        prefix = "" if self.page == "README.md" else Path(self.page).stem + "-"
        return f"{prefix}{self.lang}-line{self.line}"

    def commands(self) -> list[tuple[int, str]]:
        """Shell commands: continuation lines joined, comments and blank lines dropped."""
        out: list[tuple[int, str]] = []
        pending: tuple[int, str] | None = None
        for number, text in self.code:
            text = _strip_comment(text).rstrip()
            if pending is not None:
                number, text = pending[0], pending[1] + " " + text.lstrip()
                pending = None
            if text.endswith("\\"):
                pending = (number, text[:-1].rstrip())
                continue
            text = text.strip()
            if text.startswith("$ "):
                text = text[2:]
            if text:
                out.append((number, text))
        return out


def _strip_comment(line: str) -> str:
    """The line without a trailing ``# comment`` (a ``#`` outside quotes, after a blank)."""
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i]
    return line


def readme_blocks(text: str, page: str = "README.md") -> list[Block]:
    """The fenced blocks the contract covers: ```sh (also bash, shell) and ```python."""
    blocks = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        m = re.match(r"^```\s*([\w+-]*)\s*$", lines[i])
        if not m:
            i += 1
            continue
        lang, start = m.group(1).lower(), i + 1
        j = start
        while j < len(lines) and not lines[j].startswith("```"):
            j += 1
        if lang in ("sh", "bash", "shell", "console", "python", "py"):
            kind = "python" if lang in ("python", "py") else "sh"
            blocks.append(Block(kind, start + 1, [(k + 1, lines[k]) for k in range(start, j)],
                                page))
        i = j + 1
    return blocks


#: the pages whose commands are a contract: the README, then the docs pages
#: (docs/deployment.md's commands are for three computers: tests/test_deployment.py runs
#: them on three network namespaces)
PAGES = [README, *sorted(p for p in (ROOT / "docs").glob("*.md") if p.name != "deployment.md")]
BLOCKS = [b for page in PAGES
          for b in readme_blocks(page.read_text(encoding="utf-8"),
                                 str(page.relative_to(ROOT)))]


# ---------------------------------------------------------------------------------------------
# Rewriting a command by the rules of the module docstring


_TTY_USB = re.compile(r"/dev/tty(?:USB|ACM|S)(\d+)")
_SOCKET = re.compile(r"socket://([\w.-]+):(\d+)")


def _free_base(n: int) -> int:
    """A base port with ``n`` consecutive free ports in this engineer's range."""
    lo, hi = PORT_RANGE
    start = lo + (os.getpid() * 7) % (hi - lo - 50)
    for base in range(start, hi - n, n + 1):
        socks = []
        try:
            for k in range(n):
                s = socket.socket()
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free ports for an emulator")


def drop_install_and_pytest(command: str) -> str:
    """Rule 1: ``pip install … && p3dx run`` → ``p3dx run``; only pip/pytest → ""."""
    parts = [p.strip() for p in command.split("&&")]
    kept = [p for p in parts
            if not re.match(r"^(python3? -m )?pip3? install\b", p)
            and not re.match(r"^(python3? -m )?pytest\b", p)]
    return " && ".join(kept)


def robot_numbers(command: str) -> list[int]:
    """Rule 2: the emulated robot each real-robot URL of ``command`` stands for."""
    numbers = [int(m.group(1)) for m in _TTY_USB.finditer(command)]
    numbers += [int(m.group(2)) - 8101 for m in _SOCKET.finditer(command)
                if 8101 <= int(m.group(2)) < 8201]
    return numbers


def substitute_robots(command: str, base: int) -> str:
    command = _TTY_USB.sub(lambda m: f"socket://127.0.0.1:{base + int(m.group(1))}", command)

    def sock(m: re.Match[str]) -> str:
        port = int(m.group(2))
        return f"socket://127.0.0.1:{base + port - 8101}" if 8101 <= port < 8201 else m.group(0)

    return _SOCKET.sub(sock, command)


def shorten_run(command: str) -> tuple[str, bool]:
    """Rule 3 (and whether rule 4's confirmation applies): each ``p3dx run`` segment of the
    command gets its --duration capped. Returns the command and "runs on robots"."""
    on_robots = False

    def fix(m: re.Match[str]) -> str:
        nonlocal on_robots
        segment = m.group(0)
        robots = "--robot" in segment
        on_robots = on_robots or robots
        cap = REALTIME_DURATION_S if robots or "--realtime" in segment else LOCKSTEP_DURATION_S
        given = re.search(r"--duration[ =]([\d.]+)", segment)
        value = cap if given is None else min(cap, float(given.group(1)))
        segment = re.sub(r"\s--duration[ =][\d.]+", "", segment)
        return re.sub(r"^p3dx run\b", f"p3dx run --duration {value:g}", segment)

    out = re.sub(r"p3dx run\b[^|;&]*", fix, command)
    return out, on_robots


# ---------------------------------------------------------------------------------------------
# Running


@dataclass
class Service:
    command: str
    line: int
    proc: subprocess.Popen[bytes]
    log: Path
    drain: subprocess.Popen[bytes] | None = None  # copies its stdout into the log
    signalled: int | None = None


@dataclass
class BlockRun:
    """One block's commands, in the shared scratch directory."""

    cwd: Path
    env: dict[str, str]
    services: list[Service] = field(default_factory=list)
    base: int | None = None  # base port of the block's emulator
    robots: int = 0  # robots that emulator serves
    page: str = "README.md"  # where the block is, for messages

    def fail(self, line: int, command: str, ran: str, why: str, output: str = "") -> None:
        tail = "\n".join(output.strip().splitlines()[-25:])
        pytest.fail(f"{self.page} line {line}: {command!r}\n  ran as: {ran!r}\n  {why}\n"
                    f"{tail}", pytrace=False)

    # -- services --------------------------------------------------------------------------

    def start_service(self, line: int, command: str, ran: str) -> None:
        log = self.cwd / f".service-{len(self.services)}-{line}.log"
        with open(log, "wb") as out:
            proc = subprocess.Popen(["bash", "-c", f"exec {ran}"], cwd=self.cwd, env=self.env,
                                    stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=out, start_new_session=True)
        svc = Service(command, line, proc, log)
        self.services.append(svc)
        assert proc.stdout is not None
        fd = proc.stdout.fileno()
        seen = b""
        # A service that says when it is up is waited for until it says so (a loaded machine
        # starts it slowly); the others must merely still run after 2 s.
        markers = next((m for prog, m in READY_MARKERS.items() if prog in ran), ())
        deadline = time.monotonic() + (SERVICE_UP_S if markers else 2.0)
        while time.monotonic() < deadline:
            if any(m in b"\n" + seen for m in markers):
                break
            if _readable(fd, 0.1):
                chunk = os.read(fd, 65536)
                seen += chunk
                if chunk:
                    continue
            if proc.poll() is not None:
                self.fail(line, command, ran, f"exited with status {proc.returncode} before "
                          "it was up", (seen + log.read_bytes()).decode(errors="replace"))
        else:
            if markers:
                self.fail(line, command, ran, f"did not say it was up within {SERVICE_UP_S:g} s",
                          (seen + log.read_bytes()).decode(errors="replace"))
        with open(log, "ab") as out:
            out.write(seen)
            # Keep draining stdout (a full pipe would block the service) into its log.
            svc.drain = subprocess.Popen(["cat"], stdin=proc.stdout, stdout=out)

    def stop_service(self, svc: Service, sig: int) -> None:
        if svc.proc.poll() is None:
            svc.signalled = sig
            os.killpg(svc.proc.pid, sig)
        try:
            rc = svc.proc.wait(15.0)
        except subprocess.TimeoutExpired:
            os.killpg(svc.proc.pid, signal.SIGKILL)
            svc.proc.wait(5.0)
            self.fail(svc.line, svc.command, svc.command, "did not stop within 15 s of "
                      f"signal {sig}", svc.log.read_text())
        if svc.drain is not None:
            svc.drain.wait(5.0)
        text = svc.log.read_text()
        if rc not in (0, 128 + sig, -sig) or "Traceback" in text:
            self.fail(svc.line, svc.command, svc.command, f"exit status {rc} after signal "
                      f"{sig}", text)

    def close(self) -> None:
        for svc in self.services:
            if svc.proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(svc.proc.pid, signal.SIGKILL)
                svc.proc.wait(5.0)

    def ensure_emulator(self, n: int) -> int:
        """Rule 2: an emulator with at least ``n`` robots; its base port."""
        if self.base is None or self.robots < n:
            robots = max(n, 3)
            base = _free_base(robots)
            ran = f"p3dx emulate --robots {robots} --tcp {base}"
            self.start_service(0, "(test emulator)", ran)
            self.base, self.robots = base, robots
        return self.base

    # -- commands --------------------------------------------------------------------------

    def run(self, line: int, command: str) -> None:
        ran = drop_install_and_pytest(command)
        if not ran:
            return
        if m := re.fullmatch(r"kill\s+%(\d+)", ran):
            index = int(m.group(1)) - 1
            mine = [s for s in self.services if s.line != 0]
            if index >= len(mine):
                self.fail(line, command, ran, "no such background program in the block")
            self.stop_service(mine[index], signal.SIGTERM)
            return
        background = ran.endswith("&")
        ran = ran.rstrip("&").strip()
        if ran.startswith("p3dx emulate"):
            n = int(m.group(1)) if (m := re.search(r"--robots[ =](\d+)", ran)) else 1
            base = _free_base(n)
            ran = re.sub(r"\s--tcp[ =]\d+", "", ran) + f" --tcp {base}"
            self.start_service(line, command, ran)
            self.base, self.robots = base, n
            return
        numbers = robot_numbers(ran)
        if numbers:
            ran = substitute_robots(ran, self.ensure_emulator(max(numbers) + 1))
        ran, on_robots = shorten_run(ran)
        if background or ran.startswith(SERVICES):
            self.start_service(line, command, ran)
        elif ran.startswith("p3dx teleop"):
            self.run_on_terminal(line, command, ran, b"iii k", interval=0.15, quit_key=b"\x1b")
        elif on_robots:
            self.run_on_terminal(line, command, ran, b"y\n")
        else:
            self.run_plain(line, command, ran)

    def run_plain(self, line: int, command: str, ran: str) -> None:
        try:
            res = subprocess.run(["bash", "-c", "set -o pipefail\n" + ran], cwd=self.cwd,
                                 env=self.env, stdin=subprocess.DEVNULL, capture_output=True,
                                 text=True, timeout=COMMAND_TIMEOUT_S)
        except subprocess.TimeoutExpired as exc:
            self.fail(line, command, ran, f"still running after {COMMAND_TIMEOUT_S:g} s",
                      str(exc.stderr or ""))
        output = res.stdout + res.stderr
        if res.returncode != 0 or "Traceback" in output:
            self.fail(line, command, ran, f"exit status {res.returncode}", output)

    def run_on_terminal(self, line: int, command: str, ran: str, keys: bytes, *,
                        interval: float = 0.0, quit_key: bytes = b"") -> None:
        """Rule 4: the program's stdin, stdout and stderr are a terminal; ``keys`` are typed
        once it shows its first output (one every ``interval`` s), then ``quit_key``."""
        master, slave = os.openpty()
        proc = subprocess.Popen(["bash", "-c", ran], cwd=self.cwd, env=self.env, stdin=slave,
                                stdout=slave, stderr=slave, start_new_session=True)
        os.close(slave)
        output = bytearray()
        typed = False
        deadline = time.monotonic() + COMMAND_TIMEOUT_S
        try:
            while proc.poll() is None or _readable(master):
                if time.monotonic() > deadline:
                    os.killpg(proc.pid, signal.SIGKILL)
                    self.fail(line, command, ran, f"still running after {COMMAND_TIMEOUT_S:g} s",
                              output.decode(errors="replace"))
                if _readable(master, 0.05):
                    try:
                        chunk = os.read(master, 65536)
                    except OSError:
                        break
                    output += chunk
                ready = (b"Esc or Ctrl-C: quit" in output and b"link      connected" in output
                         if quit_key else b"[y/N]" in output)
                if ready and not typed:
                    typed = True
                    for k in keys:
                        os.write(master, bytes([k]))
                        time.sleep(interval)
                    if quit_key:
                        time.sleep(0.3)
                        os.write(master, quit_key)
        finally:
            os.close(master)
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5.0)
        text = output.decode(errors="replace")
        if not typed:
            self.fail(line, command, ran, "never asked for its input", text)
        if proc.returncode != 0 or "Traceback" in text:
            self.fail(line, command, ran, f"exit status {proc.returncode}", text)

    def run_python(self, line: int, code: str) -> None:
        numbers = robot_numbers(code)
        if numbers:
            code = substitute_robots(code, self.ensure_emulator(max(numbers) + 1))
        try:
            res = subprocess.run([sys.executable, "-c", code], cwd=self.cwd, env=self.env,
                                 stdin=subprocess.DEVNULL, capture_output=True, text=True,
                                 timeout=COMMAND_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.fail(line, "(python block)", code, f"still running after {COMMAND_TIMEOUT_S:g} s")
        if res.returncode != 0:
            self.fail(line, "(python block)", code, f"exit status {res.returncode}",
                      res.stdout + res.stderr)


def _readable(fd: int, timeout: float = 0.0) -> bool:
    try:
        return bool(select.select([fd], [], [], timeout)[0])
    except (OSError, ValueError):
        return False


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cwd = tmp_path_factory.mktemp("readme")
    (cwd / "fixtures").symlink_to(ROOT / "fixtures")
    return cwd


@contextlib.contextmanager
def block_run(cwd: Path, page: str = "README.md") -> Iterator[BlockRun]:
    env = dict(os.environ, PATH=BIN + os.pathsep + os.environ.get("PATH", ""),
               PYTHONUNBUFFERED="1")
    run = BlockRun(cwd, env, page=page)
    try:
        yield run
        for svc in run.services:
            if svc.proc.poll() is None:
                run.stop_service(svc, signal.SIGINT)
    finally:
        run.close()


# ---------------------------------------------------------------------------------------------
# The contract


def test_the_readme_has_runnable_examples() -> None:
    """The examples the issue asked for are in executed blocks, not only in prose."""
    commands = " ".join(c for b in BLOCKS if b.lang == "sh" for _, c in b.commands())
    for program in ("p3dx run", "p3dx emulate", "p3dx info", "p3dx teleop", "p3dx decode",
                    "p3dx plot", "p3dx calibrate", "--log", "--plot"):
        assert program in commands, program
    assert any(b.lang == "python" for b in BLOCKS)


PAGE_NAMES = sorted({b.page for b in BLOCKS}, key=lambda p: (p != "README.md", p))


@pytest.mark.parametrize("page", PAGE_NAMES)
def test_page_blocks_run(page: str, scratch: Path) -> None:
    """A page's blocks, in the page's order, in one test: a block may use what an earlier one
    of its page made (the fleet demo's logs, a run's log), whichever worker runs the test."""
    for block in (b for b in BLOCKS if b.page == page):
        with block_run(scratch, block.page) as run:
            if block.lang == "python":
                run.run_python(block.line, "\n".join(text for _, text in block.code))
            else:
                for line, command in block.commands():
                    run.run(line, command)


def test_results_table_gives_the_hold_wherever_run_reports_one() -> None:
    """The issue: sim-eight's hold/heading cell was blank while `p3dx run` reports it. `run`
    reports a hold for every stop of the reference (at least 5 samples, after the start): the
    table must then fill the cell (the numbers themselves come from `p3dx run NAME --json`)."""
    rows = {}
    for line in README.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and len(cells) == 6 and cells[0] not in ("mission", "---"):
            rows[cells[0]] = cells
    assert len(rows) == 7, rows
    for name, cells in rows.items():
        mission = load_mission(fixture("missions", f"{name}.yaml"))
        t = np.arange(int(round(mission.duration_s / mission.t0_s))) * mission.t0_s
        moving = np.asarray(mission.reference.sample(t).moving).astype(int)
        # stops: runs of "not moving" that begin after the first sample
        edges = np.flatnonzero(np.diff(np.concatenate([[1], moving, [1]])))
        stops = [(a, b) for a, b in zip(edges[::2], edges[1::2], strict=True)
                 if b - a >= 5 and a > 0]
        assert bool(cells[5]) == bool(stops), (name, cells[5], stops)
        if stops:
            assert re.fullmatch(r"[\d.]+ mm / [\d.]+° \(robust [\d.]+ mm / [\d.]+°\)",
                                cells[5]), cells[5]


# ---------------------------------------------------------------------------------------------
# The rules themselves (a rule that silently did nothing would make the contract vacuous)


def test_rules_rewrite_commands_as_documented() -> None:
    assert drop_install_and_pytest("pip install -e . && p3dx run") == "p3dx run"
    assert drop_install_and_pytest("pip install -e '.[test]' && pytest -q") == ""
    cmd = "p3dx run --robot r1=/dev/ttyUSB0 --robot r2=socket://10.0.0.5:8102 --duration 20"
    assert robot_numbers(cmd) == [0, 1]
    cmd = substitute_robots(cmd, 24100)
    assert cmd == ("p3dx run --robot r1=socket://127.0.0.1:24100 "
                   "--robot r2=socket://127.0.0.1:24101 --duration 20")
    assert shorten_run(cmd) == ("p3dx run --duration 3 --robot r1=socket://127.0.0.1:24100 "
                                "--robot r2=socket://127.0.0.1:24101", True)
    assert shorten_run("p3dx run sim-eight --json | head -1") == \
        ("p3dx run --duration 15 sim-eight --json | head -1", False)
    assert shorten_run("p3dx run --duration 5") == ("p3dx run --duration 5", False)
    block = readme_blocks("x\n```sh\np3dx info \\\n  /dev/ttyUSB0   # a comment\n"
                          "echo '#not a comment'\n```\n    p3dx teleop URL\n")
    assert [b.commands() for b in block] == [[(3, "p3dx info /dev/ttyUSB0"),
                                              (5, "echo '#not a comment'")]]


def test_a_failing_command_fails_the_contract(tmp_path: Path) -> None:
    with block_run(tmp_path) as run:
        with pytest.raises(pytest.fail.Exception, match=r"(?s)line 7: 'p3dx run sim-circel'.*"
                           r"exit status 2"):
            run.run(7, "p3dx run sim-circel")
        # pipefail: the left side counts (a missing file is bad input: exit 2, head's is 0)
        with pytest.raises(pytest.fail.Exception, match="exit status 2"):
            run.run(8, "p3dx decode missing.mcap | head -n 3")


def test_the_quick_start_installs_every_extra_the_pages_need() -> None:
    """The promise above ("every command runs as shown") holds after the Quick start's first
    command: it installs each extra some page's command needs (`p3dx.tools.extras.needed`,
    the table every command's refusal comes from)."""
    import shlex

    from p3dx.tools import cli
    from p3dx.tools.extras import needed

    text = README.read_text()
    first = text.split("<!-- quickstart-main -->", 1)[1].split("```sh\n", 1)[1].split("\n")[0]
    match = re.search(r"pip install -e '\.\[([\w,]+)\]'", first)
    installed = set(match.group(1).split(",")) if match else set()
    parser = cli.build_parser()
    wanted: dict[str, str] = {}
    for block in BLOCKS:
        for _, command in block.commands() if block.lang == "sh" else []:
            for part in re.split(r"\|\||&&|[|;&]", command):
                words = shlex.split(part, comments=True)
                while words and (words[0] == "env" or "=" in words[0]):  # env VAR=value p3dx
                    words = words[1:]
                if words[:1] != ["p3dx"] or len(words) < 2:
                    continue
                args = parser.parse_args(words[1:])
                for _, extra, _ in needed(args):
                    wanted.setdefault(extra, f"{block.page}: {part.strip()}")
    assert wanted  # the pages do use extras (plot, fleet, ros2)
    missing = {extra: where for extra, where in wanted.items() if extra not in installed}
    assert not missing, f"the Quick start's {first!r} does not install: {missing}"


def test_the_missions_page_shows_the_example_mission_it_copies() -> None:
    """docs/missions.md's "A mission from scratch" shows fixtures/examples/square.yaml, which
    its commands copy and run: the two must not drift apart."""
    page = (ROOT / "docs" / "missions.md").read_text()
    section = page.split("## A mission from scratch", 1)[1]
    shown = section.split("```yaml\n", 1)[1].split("```", 1)[0]
    example = (ROOT / "fixtures" / "examples" / "square.yaml").read_text()
    assert shown.strip() == "\n".join(
        line for line in example.splitlines() if not line.startswith("#")).strip()
