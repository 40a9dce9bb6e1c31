"""`p3dx fleet` as the README shows it: the walkthrough's commands run exactly as printed
against `p3dx fleet demo` (emulated robots, daemons, Zenoh on free loopback ports), every
command's answers (accepted / rejected with the reason / no answer), the live table."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"


def fleet_walkthrough() -> list[str]:
    """The commands of the first ```sh block of the README's fleet section."""
    text = README.read_text()
    section = text[text.index("\n## The fleet\n"):]
    section = section[:section.index("\n## ", 5)]
    block = re.search(r"```sh\n(.*?)```", section, re.S)
    assert block, "the README's fleet section has no ```sh block"
    return [line.strip() for line in block.group(1).splitlines()
            if line.strip() and not line.strip().startswith("#")]


def _sh(cmd: str, cwd: Path, timeout: float = 90.0) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.pop("P3DX_FLEET", None)
    return subprocess.run(cmd, shell=True, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.timeout(240)
def test_the_readme_fleet_walkthrough_runs_verbatim(tmp_path: Path) -> None:
    commands = fleet_walkthrough()
    assert commands[0] == "p3dx fleet demo" and commands[-1] == "p3dx fleet demo --stop"
    out: dict[str, str] = {}
    try:
        for cmd in commands:
            if cmd.startswith("p3dx fleet formation"):
                # First a mistyped shape: rejected by every robot, said so, exit 1, and no
                # error left in their states.
                bad = _sh('p3dx fleet formation "{colum: {spacing_m: 0.8}}"', tmp_path)
                assert bad.returncode == 1, bad.stdout + bad.stderr
                for robot in ("r1", "r2", "r3"):
                    assert re.search(rf"rejected by {robot}: .*colum: unknown shape",
                                     bad.stdout), bad.stdout
                assert "accepted by nobody" in bad.stdout
                status = _sh("p3dx fleet status --once", tmp_path)
                assert "colum" not in status.stdout and "rejected" not in status.stdout, \
                    status.stdout
                # No fleet config where one is looked for: one line naming the search order.
                elsewhere = tmp_path / "elsewhere"
                elsewhere.mkdir()
                none = _sh("p3dx fleet status --once", elsewhere)
                assert none.returncode == 2 and "P3DX_FLEET" in none.stderr, none.stderr
            r = _sh(cmd, tmp_path)
            out[cmd] = r.stdout
            assert r.returncode == 0, f"{cmd}: exit {r.returncode}\n{r.stdout}\n{r.stderr}"
    finally:
        if (tmp_path / "fleet.yaml").exists():
            _sh("p3dx fleet demo --stop", tmp_path)
    status = out["p3dx fleet status --once"]
    assert all(re.search(rf"r{i}\s+idle", status) for i in (1, 2, 3)), status
    watched = out["p3dx fleet start exp-line --duration 6 --in 1"]
    assert "start: accepted by r1, r2, r3" in watched
    # p3dx run's figures; 6 s are too short for a steady state, and the table says so
    assert "no steady state in this run" in watched and "mission done" in watched, watched
    assert "ss max" not in watched and "times the paper's" not in watched
    assert re.search(r"\n  r2 +\d+\.\d", watched), watched
    assert "accepted by r1, r2, r3" in out["p3dx fleet formation \"{column: {spacing_m: 0.8}}\""]
    assert "estop: accepted by r1, r2, r3" in out["p3dx fleet estop"]
    assert "already running" not in out["p3dx fleet start exp-line --in 1 --detach"]
    assert not (tmp_path / "fleet.yaml").exists()


def test_the_live_table_is_redrawn_in_place_on_a_terminal_only() -> None:
    from p3dx.fleet.status import LiveTable

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty, pipe = Tty(), io.StringIO()
    for out in (tty, pipe):
        live = LiveTable(out)
        live.show("head\nrow 1\nrow 2")
        live.above("  [r1] info: event")
        live.show("head\nrow 1\nrow 2")
        live.show("head\nrow 1\nrow 3")
    # on a terminal: back over the 3 lines of the table, cleared, drawn again
    assert tty.getvalue().count("\x1b[3F\x1b[J") == 2
    assert tty.getvalue().endswith("head\nrow 1\nrow 3\n")
    # not a terminal: plain blocks, no escape sequences
    assert "\x1b" not in pipe.getvalue() and pipe.getvalue().count("head\n") == 3


@pytest.mark.parametrize("args, field", [
    (["formation", "{column: {spacing_m: 0.8}}", "--in", "-5"], "--in"),
    (["formation", "{column: {spacing_m: 0.8}}", "--in", "nan"], "--in"),
    (["formation", "{column: {spacing_m: 0.8}}", "--blend", "-1"], "--blend"),
    (["formation", "{column: {spacing_m: 0.8}}", "--blend", "601"], "--blend"),
    (["stop", "--timeout", "-1"], "--timeout"),
    (["estop", "--timeout", "inf"], "--timeout"),
])
def test_out_of_range_options_are_refused_before_anything_is_sent(args: list[str], field: str,
                                                                   capsys) -> None:
    """Sent, they were refused by every daemon as out of range (no answer, an error left in
    each robot's state); now they are bad input, exit 2, before any connection."""
    from p3dx.tools.cli import main

    assert main(["fleet", "--fleet", "x", "--connect", "tcp/127.0.0.1:9", *args]) == 2
    err = capsys.readouterr().err
    assert f"{field}: expected" in err and err.count("\n") == 1, err


class _Writes(io.StringIO):
    """A terminal that records each write: a line must arrive whole."""

    def __init__(self) -> None:
        super().__init__()
        self.writes: list[str] = []

    def isatty(self) -> bool:
        return True

    def write(self, text: str) -> int:
        self.writes.append(text)
        return super().write(text)


def test_the_table_fits_80_columns_and_event_lines_arrive_whole() -> None:
    """Issue 22: the table was 84 columns (wrapped on 80×24, stale lines when redrawn), and an
    event line from Zenoh's thread could be cut by the main thread's ("starts in 0.97
    smission exp-line-…")."""
    import threading

    from p3dx import fleet as FL
    from p3dx.fleet.operator import Watcher
    from p3dx.fleet.status import LiveTable, say_line

    out = _Writes()
    bus = FL.Bus("cols", FL.BusConfig())
    try:
        w = Watcher(bus, "cols", out=out)
        w.states["r1"] = FL.StateMsg(
            "r1", 1e12, 1, 1e12, (-12.345, 103.25, 0.0, -0.512, -2.5), 0.2, "follower",
            mission="exp-line-123456789", k=1234567, err_m=1.2345, rejected=12345,
            error="leader r9: no state for 2.0 s; stopped, waiting for it to come back " * 2)
        table = w.table(["r1", "r2"])
        rows = [line for line in table.splitlines() if "error:" not in line]
        assert max(len(line) for line in rows) <= 79, table  # the columns fit
        assert "error: leader r9: no state" in table and "(not seen)" in table
        on_screen = _Writes()
        LiveTable(on_screen).show("12:00:00  mission m  waiting: " + "r3 left it; " * 12
                                  + "\n" + table)
        shown = on_screen.getvalue().splitlines()
        assert max(len(line) for line in shown) <= 79, shown  # long lines wrapped, not cut
        assert "come back" in on_screen.getvalue()  # the end of the error is still there

        def events() -> None:
            for i in range(200):
                w.say(f"  [r2] info: mission exp-line-1: accepted; starts in {i / 100:.2f} s")

        th = threading.Thread(target=events)
        th.start()
        for _ in range(200):
            say_line(out, "mission exp-line-1 (exp-line, 30 s, robots r1, r2) starts at 12:00")
        th.join()
        w.live = LiveTable(out)
        w.live.show(table)
        w.say("  [r1] warning: an event above the table")
        assert all(text.endswith("\n") for text in out.writes if not text.startswith("\x1b"))
        assert {line for line in out.getvalue().splitlines() if "starts" in line} == {
            f"  [r2] info: mission exp-line-1: accepted; starts in {i / 100:.2f} s"
            for i in range(200)} | {
            "mission exp-line-1 (exp-line, 30 s, robots r1, r2) starts at 12:00"}
    finally:
        bus.close()
