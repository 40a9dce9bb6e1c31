"""No local file makes a program crash, flood the terminal or run what it cannot (issue 9,
items 5 to 7): missions (`run`, `fleet start`), robot params (`run --params`), daemon configs
(`daemon`) and worlds (`emulate --world`) all go through `p3dx.safe_yaml`.

Each hostile file must give exit status 2 and one short line on stderr that names the file,
never a traceback; nothing starts.
"""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import pytest

from p3dx.control.mission import MissionError, load_mission
from p3dx.paths import fixture
from p3dx.safe_yaml import MAX_FILE_BYTES, load, quote
from p3dx.tools import cli

MISSION = fixture("missions", "sim-line.yaml").read_text()


def _bomb(levels: int = 9) -> str:
    """The "billion laughs" in YAML: each level lists the previous one nine times."""
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels):
        refs = ", ".join([f"*a{i - 1}"] * 9)
        lines.append(f"a{i}: &a{i} [{refs}]")
    return "\n".join(lines) + "\n"


HOSTILE: dict[str, str] = {
    # a 400-digit integer where a number goes (OverflowError in float())
    "huge integer": MISSION.replace("duration_s: 60", "duration_s: " + "9" * 400),
    # two unknown keys of different types (sorting them raised TypeError)
    "mixed unknown keys": MISSION + "1: one\nextra: two\n",
    # 5000-deep nesting (RecursionError in the composer)
    "deep nesting": MISSION + "deep: " + "[" * 5000 + "]" * 5000 + "\n",
    # an alias bomb: 1.1 kB that expands to 9**9 strings
    "alias bomb": MISSION + _bomb(),
    # a binary file
    "binary": "\x00\x01\x02\xff",
}


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_bytes(text.encode("utf-8", "surrogateescape") if "\xff" not in text
                  else bytes(ord(c) for c in text))
    return p


def _one_line_error(capsys: pytest.CaptureFixture[str], rc: int, path: Path) -> str:
    out = capsys.readouterr()
    assert rc == 2, (rc, out.err[:500])
    assert "Traceback" not in out.err
    assert str(path) in out.err, out.err[:500]
    assert len(out.err) < 600 and out.err.count("\n") == 1, out.err[:600]
    return out.err


@pytest.mark.parametrize("case", list(HOSTILE))
def test_hostile_mission_run(case: str, tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, "m.yaml", HOSTILE[case])
    tracemalloc.start()
    try:
        rc = cli.main(["run", str(path), "--duration", "1"])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    _one_line_error(capsys, rc, path)
    # refused before anything expands: memory, not time (a loaded machine is slow, not big)
    assert peak < 20 * 1024 * 1024, peak


@pytest.mark.parametrize("case", ["huge integer", "deep nesting", "alias bomb", "binary"])
def test_hostile_mission_fleet_start(case: str, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, "m.yaml", HOSTILE[case])
    rc = cli.main(["fleet", "start", str(path)])
    _one_line_error(capsys, rc, path)


def _daemon_config(extra: str) -> str:
    return fixture("fleet", "r1.yaml").read_text() + extra


@pytest.mark.parametrize("extra", [
    "big: " + "9" * 400 + "\n",
    "1: one\nextra: two\n",
    "deep: " + "[" * 5000 + "]" * 5000 + "\n",
    _bomb(),
], ids=["huge integer", "mixed unknown keys", "deep nesting", "alias bomb"])
def test_hostile_daemon_config(extra: str, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, "r1.yaml", _daemon_config(extra))
    rc = cli.main(["daemon", str(path)])
    _one_line_error(capsys, rc, path)


@pytest.mark.parametrize("text", [
    "theta: [" + "9" * 400 + ", 1, 1, 1, 1, 1]\n",
    "deep: " + "[" * 5000 + "]" * 5000 + "\n",
    _bomb(),
    "\x00\x01binary",
], ids=["huge integer", "deep nesting", "alias bomb", "binary"])
def test_hostile_params_file(text: str, tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, "robot.yaml", text)
    rc = cli.main(["run", "--params", str(path), "--duration", "1"])
    _one_line_error(capsys, rc, path)


@pytest.mark.parametrize("text", [
    "walls: [" + "9" * 400 + "]\n",
    "deep: " + "[" * 5000 + "]" * 5000 + "\n",
    _bomb(),
], ids=["huge integer", "deep nesting", "alias bomb"])
def test_hostile_world_file(text: str, tmp_path: Path,
                            capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, "world.yaml", text)
    rc = cli.main(["emulate", "--world", str(path), "--tcp", "0"])
    _one_line_error(capsys, rc, path)


def test_an_oversized_file_is_refused_before_it_is_parsed(tmp_path: Path) -> None:
    # 50 MB of polyline points used to parse for 25 s and then run
    path = tmp_path / "big.yaml"
    with path.open("w") as f:
        f.write(MISSION)
        f.write("junk:\n")
        row = "  - [1.0, 2.0]\n"
        f.write(row * (50 * 1024 * 1024 // len(row)))
    tracemalloc.start()
    try:
        with pytest.raises(MissionError, match=r"big\.yaml: the mission file is larger than"):
            load_mission(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 5 * 1024 * 1024, peak  # refused without reading the 50 MB
    assert path.stat().st_size > MAX_FILE_BYTES


def test_the_network_path_uses_the_same_loader() -> None:
    from p3dx.fleet.missions import mission_data

    with pytest.raises(MissionError, match="more than 20000 values"):
        mission_data(_bomb(6), "start message")
    with pytest.raises(MissionError, match="integer of 400 digits"):
        mission_data("a: " + "1" * 400, "start message")


def test_quoted_values_are_cut() -> None:
    assert len(quote("x" * 10_000)) <= 60
    assert len(quote(10 ** 400)) <= 60
    huge = load(_bomb(4), "b")  # 9**3 strings, shared through aliases
    assert len(quote(huge)) <= 60


# ---- values refused instead of silently changed (item 7)


def _mission(tmp_path: Path, old: str, new: str) -> Path:
    assert old in MISSION
    p = tmp_path / "m.yaml"
    p.write_text(MISSION.replace(old, new))
    return p


@pytest.mark.parametrize(("old", "new", "message"), [
    ("controller:", "emulator: {latency_cycles: 1.5}\ncontroller:",
     r"m\.yaml: emulator\.latency_cycles: expected a whole number from 0 to 10, got 1\.5"),
    ("name: r2", 'name: ""', r"m\.yaml: robots\[1\]\.name: expected a robot name \(a letter"),
    ("name: r2", 'name: "r/*1"', r"robots\[1\]\.name: expected a robot name .*got 'r/\*1'"),
    ("name: r2", "name: 2r", r"robots\[1\]\.name: expected a robot name"),
    ("name: r2", "name: r-2", r"robots\[1\]\.name: expected a robot name"),
    ("name: r2", "name: " + "r" * 33, r"robots\[1\]\.name: expected a robot name"),
])
def test_values_that_cannot_work_are_refused(tmp_path: Path, old: str, new: str,
                                             message: str) -> None:
    with pytest.raises(MissionError, match=message):
        load_mission(_mission(tmp_path, old, new))


def test_a_whole_float_is_a_whole_number(tmp_path: Path) -> None:
    m = load_mission(_mission(tmp_path, "controller:", "emulator: {latency_cycles: 2.0}\n"
                                                       "controller:"))
    assert m.emulator.latency_cycles == 2
