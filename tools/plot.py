"""``p3dx plot LOG.mcap …``: the figures of logged missions as PNG, one per mission.

A ``p3dx run --log`` log holds one mission: ``LOG.png``. A daemon's log holds every mission
its robot ran, each drawn on its own from its start (``LOG-<mission id>.png``); several
robots' daemon logs draw each mission they share with all their robots together
(``<mission id>.png`` beside the first log). ``--mission`` picks one (see `p3dx.log.missions`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from p3dx.tools.cli import ToolError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", nargs="+",
                   help="an MCAP log written by p3dx run --log or p3dx daemon; several daemon "
                        "logs (one per robot) draw each mission's robots together")
    p.add_argument("-o", "--out", metavar="FILE.png",
                   help="output (default: LOG.png, LOG-<mission>.png for a daemon's log); "
                        "with several figures, -<mission> is added to its name")
    p.add_argument("--mission", metavar="N|ID",
                   help="only this mission: its number in the log (1 = the first) or its id")
    p.add_argument("--force", action="store_true",
                   help="the same as --overwrite (kept for older scripts)")


def record_from_log(path: str):  # -> tuple[RunRecord, list[str]]
    """The record of a log's first mission and its robots."""
    record, names, _ = read_mission_log(path)
    return record, names


def read_mission_log(path: str):  # -> tuple[RunRecord, list[str], dict | None]
    """A log's first mission: its record, its robots and its ``/mission/info`` (None in
    older logs)."""
    plot = mission_plots([path])[0]
    return plot.record, plot.names, plot.info


def mission_plots(paths: list[str], which: str | None = None, *,
                  skipped: list[str] | None = None) -> list:  # -> list[MissionPlot]
    """What each figure draws, in the order the missions started. A mission that ended
    before its first step has nothing to draw: left out (said in ``skipped``), or an error
    when it is the one asked for, or when no mission has anything."""
    from p3dx.log.missions import MissionLogError, mission_plot, missions_in, pick

    try:
        missions = missions_in(paths)
        if which is not None:
            missions = [pick(missions, which, ", ".join(paths))]
        plots = []
        for segs in missions:
            try:
                plots.append(mission_plot(segs))
            except MissionLogError as exc:
                if which is not None:
                    raise
                if skipped is not None:
                    skipped.append(str(exc))
    except MissionLogError as exc:
        raise ToolError(str(exc)) from None
    if not plots:
        raise ToolError(f"{', '.join(paths)}: no mission in it has a cycle logged")
    return plots


def output_names(paths: list[str], plots: list, out: str | None) -> list[str]:
    """Where each figure goes (see the module doc); a mission id twice (restarted in one
    log) gets -2, -3 …"""
    from p3dx.log.missions import file_part

    first = Path(paths[0])
    names: list[str] = []
    for plot in plots:
        mid = plot.mission
        if out is not None:
            base = Path(out)
            name = str(base) if len(plots) == 1 else \
                str(base.with_name(f"{base.stem}-{file_part(mid or 'mission')}{base.suffix}"))
        elif mid is None:
            name = str(first.with_suffix(".png"))
        elif len(paths) == 1:
            name = str(first.with_name(f"{first.stem}-{file_part(mid)}.png"))
        else:
            name = str(first.with_name(f"{file_part(mid)}.png"))
        stem, n = name, 2
        while name in names:
            name = str(Path(stem).with_name(f"{Path(stem).stem}-{n}{Path(stem).suffix}"))
            n += 1
        names.append(name)
    return names


def run(args: argparse.Namespace) -> int:
    from p3dx.tools.extras import require

    require("matplotlib", "plot")
    from p3dx.plots import plot_run

    for log in args.log:
        if not Path(log).is_file():
            raise ToolError(f"{log}: no such file")
        if Path(log).stat().st_size == 0:
            raise ToolError(f"{log}: empty file (0 bytes): nothing was logged in it")
    skipped: list[str] = []
    plots = mission_plots(args.log, args.mission, skipped=skipped)
    outs = output_names(args.log, plots, args.out)
    # A figure made earlier (maybe of another run, maybe annotated) is not replaced unasked,
    # and every figure's path is checked before the first is drawn.
    from p3dx.paths import check_output

    overwrite = bool(getattr(args, "overwrite", False) or args.force)
    existing = [o for o in outs if Path(o).exists() and not overwrite]
    if len(existing) > 1:  # each named, in one line
        raise ToolError(f"figures {', '.join(existing)}: the files exist; not replacing them "
                        "(--overwrite replaces them)")
    for out in outs:
        check_output(out, "--out" if args.out else "figure", overwrite=overwrite)
    for line in skipped:
        print(f"no figure: {line}", file=sys.stderr)
    for plot, out in zip(plots, outs, strict=True):
        duration = (plot.info or {}).get("duration_s")  # to say when a run ended early
        plot_run(None, plot.record, plot.names, out, title=plot.title,
                 duration_s=float(duration) if duration is not None else None)
        print(out)
    return 0
