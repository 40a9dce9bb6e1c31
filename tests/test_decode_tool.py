"""`p3dx decode` on the capture fixture, hex text and bad input."""

from __future__ import annotations

import json
import subprocess
import sys

from p3dx import protocol as P
from p3dx.paths import fixture

CAPTURE = fixture("protocol", "capture.hex")


def run_decode(*args: str, stdin: bytes | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "p3dx", "decode", *args],
                          input=stdin, capture_output=True, timeout=60)


def test_capture_decodes_in_order_with_si_values_and_summary() -> None:
    result = run_decode("--hex", str(CAPTURE))
    assert result.returncode == 0, result.stderr
    records = [json.loads(line) for line in result.stdout.splitlines()]
    names = [r["name"] for r in records]
    assert names[:4] == ["SYNC_REPLY", "SYNC_REPLY", "SYNC2_REPLY", "CONFIG"]
    assert names.count("SIP") == 11
    assert names.index("REJECTED") == 4 + 7  # the eighth SIP had its checksum corrupted
    sips = [r for r in records if r["name"] == "SIP"]
    # XPOS is a 15-bit counter: raw values wrap, the SI value is of the masked counter.
    assert all(r["si"]["v_mps"] == 0.3 for r in sips)
    assert sips[0]["si"]["x_m"] == sips[0]["fields"]["xpos"] / 1000
    sync2 = records[2]["fields"]
    assert (sync2["name"], sync2["subtype"]) == ("Pioneer3", "p3dx-sh")
    assert "1 bad checksums" in result.stderr.decode()


def test_raw_binary_from_stdin_as_client_commands() -> None:
    data = b"junk" + P.Vel(-300).encode() + P.RVel(25).encode() + P.Vel2(-5, 10).encode()
    result = run_decode("--from", "client", "-", stdin=data)
    assert result.returncode == 0, result.stderr
    records = [json.loads(line) for line in result.stdout.splitlines()]
    assert [r["name"] for r in records] == ["VEL", "RVEL", "VEL2"]
    assert records[0]["si"] == {"v_mps": -0.3}
    assert records[2]["fields"] == {"left": -5, "right": 10}
    assert "4 skipped bytes" in result.stderr.decode()


def test_bad_input_gives_one_line_not_a_traceback(tmp_path) -> None:
    bad = tmp_path / "bad.hex"
    bad.write_text("fa fb zz\n")
    result = run_decode("--hex", str(bad))
    assert result.returncode != 0
    err = result.stderr.decode()
    assert "bad.hex" in err and "hex" in err and "Traceback" not in err
    missing = run_decode(str(tmp_path / "nothing.bin"))
    assert missing.returncode != 0 and "no such file" in missing.stderr.decode()
    unknown = run_decode("--subtype", "p9zz", "--hex", str(CAPTURE))
    assert unknown.returncode != 0 and "p9zz" in unknown.stderr.decode()


def test_mcap_log_decodes_per_robot_and_direction(tmp_path) -> None:
    from p3dx.log import LogWriter

    path = tmp_path / "raw.mcap"
    sip = P.Sip(0x33, 10, 20, 30, 300, 300, 125, 0, 30, 1, 0, ())
    with LogWriter(path) as log:
        # Two robots' streams cut mid-frame and interleaved: each must stay whole.
        for robot, offset in (("a", 0), ("b", 1000)):
            frame = sip._replace(xpos=offset + 10).encode()
            log.raw(robot, "rx", 1.0, frame[:7])
        for robot, offset in (("a", 0), ("b", 1000)):
            frame = sip._replace(xpos=offset + 10).encode()
            log.raw(robot, "rx", 1.1, frame[7:])
        log.raw("a", "tx", 1.2, P.Vel(250).encode())
    result = run_decode(str(path))
    assert result.returncode == 0, result.stderr
    records = [json.loads(line) for line in result.stdout.splitlines()]
    sips = {r["robot"]: r["fields"]["xpos"] for r in records if r["name"] == "SIP"}
    assert sips == {"a": 10, "b": 1010}
    vel = [r for r in records if r["name"] == "VEL"]
    assert vel[0]["robot"] == "a" and vel[0]["source"] == "client" and vel[0]["t"] == 1.2
