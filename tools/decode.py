"""``p3dx decode``: one JSON object per frame of a raw capture, a hex dump or an MCAP log."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, TextIO

from p3dx import protocol as P
from p3dx.tools.cli import ToolError

_HEX_CLEAN = re.compile(r"(#[^\n]*)|(0x)|[\s:,]")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", nargs="?", default="-",
                   help="raw bytes, hex text (--hex) or an MCAP log (.mcap); - for stdin")
    p.add_argument("--hex", action="store_true",
                   help="input is hex text (whitespace, ':' and '#' comments ignored)")
    p.add_argument("--from", dest="source", choices=["robot", "client"], default="robot",
                   help="who sent the bytes of a raw capture (MCAP logs say it themselves)")
    p.add_argument("--subtype", default="p3dx-sh",
                   help="robot parameters for the SI values (p3dx-sh: 1 mm units; p3dx: 0.485)")


_MCAP_MAGIC = b"\x89MCAP0\r\n"


def _mcap_truncated(path: Path) -> bool:
    """A closed MCAP file ends with the magic bytes after its footer; a cut one does not."""
    size = path.stat().st_size
    if size < 2 * len(_MCAP_MAGIC):
        return True
    with path.open("rb") as f:
        f.seek(size - len(_MCAP_MAGIC))
        return f.read() != _MCAP_MAGIC


def parse_hex(text: str, name: str) -> bytes:
    cleaned = _HEX_CLEAN.sub("", text)
    try:
        return bytes.fromhex(cleaned)
    except ValueError as exc:
        raise ToolError(f"{name}: not hex text ({exc}); drop --hex for a binary capture") from None


class SiConverter:
    """Adds SI values to decoded fields, with the robot's own conversions (`RobotParams`)."""

    def __init__(self, params: Any) -> None:
        self.params = params

    @classmethod
    def for_subtype(cls, subtype: str) -> SiConverter:
        from p3dx.params import builtin_params

        return cls(builtin_params(subtype))

    def si(self, packet: Any) -> dict[str, float]:
        prm = self.params
        if isinstance(packet, P.Sip):
            left, right = prm.vel_units_to_mps(packet.l_vel), prm.vel_units_to_mps(packet.r_vel)
            v, w = prm.body_velocity(left, right)
            if packet.rotvel is not None:
                w = math.radians(packet.rotvel / 10)
            out = {
                "x_m": prm.pos_units_to_m(packet.xpos & 0x7FFF),
                "y_m": prm.pos_units_to_m(packet.ypos & 0x7FFF),
                "yaw_rad": prm.heading_units_to_rad(packet.thpos),
                "v_mps": v, "w_radps": w, "left_mps": left, "right_mps": right,
                "battery_v": packet.battery / 10,
            }
            if packet.battery_x10 is not None:
                out["battery_v"] = packet.battery_x10 / 10
            return out
        if isinstance(packet, P.Vel | P.SetV):
            return {"v_mps": packet.value / 1000}
        if isinstance(packet, P.RVel | P.Rotate | P.SetRV):
            return {"w_radps": math.radians(packet.value)}
        if isinstance(packet, P.Head | P.DHead):
            return {"yaw_rad": math.radians(packet.value)}
        if isinstance(packet, P.Move):
            return {"d_m": packet.value / 1000}
        if isinstance(packet, P.SetA):
            return {"a_mps2": packet.value / 1000}
        if isinstance(packet, P.SetRA):
            return {"a_radps2": math.radians(packet.value)}
        if isinstance(packet, P.Config) and packet.trans_vel_max is not None:
            return {
                "trans_vel_max_mps": packet.trans_vel_max / 1000,
                "rot_vel_max_radps": math.radians(packet.rot_vel_max or 0),
                "trans_vel_top_mps": (packet.trans_vel_top or 0) / 1000,
                "rot_vel_top_radps": math.radians(packet.rot_vel_top or 0),
            }
        return {}


Chunk = tuple[str | None, str, float | None, bytes]  # robot, source, time, bytes


def frame_records(chunks: Iterable[Chunk], conv: SiConverter) -> Iterator[dict[str, Any]]:
    """JSON-ready records for every frame in byte chunks of ``(robot, source, t, data)``;
    each robot and direction has its own decoder, so interleaved streams stay apart."""
    decoders: dict[tuple[str | None, str], P.Decoder] = {}

    def records(robot: str | None, source: str, t: float | None,
                packets: list[Any]) -> Iterator[dict[str, Any]]:
        for packet in packets:
            rec: dict[str, Any] = {"robot": robot} if robot is not None else {}
            if isinstance(packet, P.Rejected):
                rec.update({"name": "REJECTED", "source": source, "checksum": "bad",
                            "reason": packet.reason, "hex": packet.frame.hex()})
                yield rec
                continue
            rec.update({"name": P.packet_name(packet), "id": P.packet_id_of(packet),
                        "source": source})
            if t is not None:
                rec["t"] = t
            rec["checksum"] = "ok"
            rec["fields"] = P.packet_fields(packet)
            si = conv.si(packet)
            if si:
                rec["si"] = si
            yield rec

    for robot, source, t, data in chunks:
        key = (robot, source)
        if key not in decoders:
            decoders[key] = P.Decoder(source, keep_rejects=True)  # type: ignore[arg-type]
        yield from records(robot, source, t, decoders[key].feed(data))
    for (robot, source), decoder in decoders.items():
        yield from records(robot, source, None, decoder.flush())
    yield {"summary": {(f"{r} {s}" if r else s): vars(d.stats)
                       for (r, s), d in decoders.items()}}


def _input_chunks(args: argparse.Namespace) -> Iterator[Chunk]:
    name = args.file
    if name != "-" and name.endswith(".mcap"):
        from p3dx.log import read_raw

        if not Path(name).is_file():
            raise ToolError(f"{name}: no such file")
        if Path(name).stat().st_size == 0:  # not "truncated": nothing was ever written to it
            raise ToolError(f"{name}: empty file (0 bytes): nothing was logged in it")
        for rec in read_raw(name):
            yield (rec.robot, "robot" if rec.direction == "rx" else "client", rec.t, rec.data)
        if _mcap_truncated(Path(name)):
            print(f"{name}: truncated MCAP (it does not end with the MCAP footer: its writer was "
                  f"killed or is still writing); decoded every complete chunk, up to the cut",
                  file=sys.stderr)
        return
    if name == "-":
        data = sys.stdin.buffer.read()
    else:
        path = Path(name)
        if not path.is_file():
            raise ToolError(f"{name}: no such file")
        data = path.read_bytes()
        if not data:
            raise ToolError(f"{name}: empty file (0 bytes): nothing to decode")
    if args.hex:
        data = parse_hex(data.decode("ascii", errors="replace"), name)
    yield (None, args.source, None, data)


def run(args: argparse.Namespace, out: TextIO | None = None) -> int:
    out = out or sys.stdout
    try:
        conv = SiConverter.for_subtype(args.subtype)
    except LookupError as exc:
        raise ToolError(str(exc)) from None
    summary: dict[str, Any] = {}
    for rec in frame_records(_input_chunks(args), conv):
        if "summary" in rec:
            summary = rec["summary"]
            continue
        out.write(json.dumps(rec) + "\n")
    for source, stats in summary.items():
        print(f"{source}: {stats['frames']} frames, {stats['bad_checksums']} bad checksums, "
              f"{stats['skipped_bytes']} skipped bytes, {stats['bad_lengths']} bad lengths, "
              f"{stats['malformed']} malformed", file=sys.stderr)
    return 0
