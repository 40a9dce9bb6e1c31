"""``p3dx plot run.mcap``: the figures of a logged mission run as PNG."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from p3dx.tools.cli import ToolError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="an MCAP log written by p3dx run --log or p3dx daemon")
    p.add_argument("-o", "--out", metavar="FILE.png", help="output (default: LOG with .png)")
    p.add_argument("--force", action="store_true",
                   help="overwrite the output if it exists (without: refused, exit 2)")


def record_from_log(path: str):  # -> tuple[RunRecord, list[str]]
    """Rebuild a run's record from its ``/mission/formation`` messages."""
    record, names, _ = read_mission_log(path)
    return record, names


def read_mission_log(path: str):  # -> tuple[RunRecord, list[str], dict | None]
    """The run's record, its robots and its ``/mission/info`` (name …; None in older logs)."""
    from p3dx.control.mission import RunRecord
    from p3dx.log import LogFormatError, read

    rows = []
    info = None
    try:
        for rec in read(path):
            if rec.topic == "/mission/formation":
                rows.append(rec.data)
            elif rec.topic == "/mission/info" and info is None:
                info = rec.data
    except (LogFormatError, OSError) as exc:
        raise ToolError(str(exc)) from None
    if not rows:
        raise ToolError(f"{path}: no /mission/formation messages (is it a mission log?)")
    names = list(rows[0]["names"])
    t = np.array([r["t_s"] for r in rows])
    measured = np.array([r["measured"] for r in rows])
    n = len(t)
    zero = np.zeros((n, len(names)))
    record = RunRecord(
        t=t, xy=np.array([r["xy"] for r in rows]), psi=np.array([r["psi"] for r in rows]),
        xi_d=np.array([r["xi_d"] for r in rows]), z=np.array([r["z"] for r in rows]),
        zd=np.array([r["zd"] for r in rows]), u=measured[:, :, 3], w=measured[:, :, 4],
        uc=zero, wc=zero, moving=np.ones(n, bool), ref_psi=np.zeros(n))
    return record, names, info


def run(args: argparse.Namespace) -> int:
    from p3dx.tools.extras import require

    require("matplotlib", "plot")
    from p3dx.tools.plotting import plot_run

    if not Path(args.log).is_file():
        raise ToolError(f"{args.log}: no such file")
    out = args.out or str(Path(args.log).with_suffix(".png"))
    # A figure made earlier (maybe of another run, maybe annotated) is not replaced unasked.
    if Path(out).exists() and not args.force:
        raise ToolError(f"{out} exists: not overwriting it (--force to replace it, or "
                        "--out another.png)")
    record, names, info = read_mission_log(args.log)
    title = str(info["name"]) if info and info.get("name") else Path(args.log).stem
    plot_run(None, record, names, out, title=title)
    print(out)
    return 0
