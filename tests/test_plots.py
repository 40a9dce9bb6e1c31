"""The figures a user looks at: the reference visible, every line labelled, the mission named,
and no figure replaced unasked."""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
import pytest

from p3dx.tools import cli
from p3dx.tools import run as run_tool

matplotlib.use("Agg")


def _short_run(mission: str, duration: float):  # -> MissionRun, Mission
    args = argparse.Namespace(mission=mission, robot=[], realtime=False, log=None, plot=None,
                              json=True, law=None, robust=False, duration=duration, params=None)
    m = run_tool.resolve_mission(args)
    result, _ = run_tool.execute(m, args, progress=False)
    return result, m


def test_the_reference_is_drawn_over_the_robots_and_the_mission_named() -> None:
    import matplotlib.pyplot as plt

    from p3dx.tools.plotting import figure_run

    result, mission = _short_run("sim-eight", 20.0)
    fig = figure_run(mission, result.record, result.names)
    try:
        ax = fig.axes[0]
        lines = {line.get_label(): line for line in ax.get_lines()}
        ref = lines["reference"]
        # The leader follows the reference within millimetres: drawn under r1, it is hidden.
        assert ref.get_zorder() > max(lines[n].get_zorder() for n in result.names)
        assert ref.get_linestyle() not in ("-", "None")
        assert ax.get_title().startswith("sim-eight:")
    finally:
        plt.close(fig)


def test_plot_of_a_log_titles_it_with_the_mission_and_never_overwrites_unasked(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from p3dx.tools.plot import read_mission_log

    log = tmp_path / "my-log-name.mcap"
    assert cli.main(["run", "exp-line", "--duration", "5", "--log", str(log), "--json"]) == 0
    _, names, info = read_mission_log(str(log))
    assert info["name"] == "exp-line" and names == ["r1", "r2", "r3"]
    png = tmp_path / "my-log-name.png"
    png.write_bytes(b"a figure someone keeps")
    capsys.readouterr()
    assert cli.main(["plot", str(log)]) == 2
    assert "exists: not overwriting it (--force" in capsys.readouterr().err
    assert png.read_bytes() == b"a figure someone keeps"
    assert cli.main(["plot", str(log), "--force"]) == 0
    assert png.read_bytes().startswith(b"\x89PNG")


def test_the_calibration_residuals_say_which_is_u_and_which_omega() -> None:
    import matplotlib.pyplot as plt

    from p3dx import calibration as C
    from p3dx.emulator import Faults
    from p3dx.params import builtin_params
    from p3dx.tools.calibrate import LockstepLink, figure_fit, run_excitation

    builder = C.RecordingBuilder("robot")
    link = LockstepLink(Faults(velocity_noise_mps=0.005), 1, builder)
    link.connect()
    run_excitation(link, "2x2", quick=True, progress=False, on_marker=builder.marker)
    cal = C.calibrate(builder.build(), builtin_params("p3dx-sh"), latency_s=0.0)
    fig = figure_fit(cal)
    try:
        legends = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in fig.axes]
        assert legends == [["measured", "simulated"], ["measured", "simulated"],
                           ["u (mm/s)", "ω (deg/s)"]]
    finally:
        plt.close(fig)
