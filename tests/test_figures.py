"""What a figure says is what it shows (issue 22, item 7): the steady state on a linear scale
and only there, every kind of line in a legend, each stop of the reference marked with the
transient it causes, a run that ended early said to have."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest

from p3dx.control.mission import load_mission, mission_metrics
from p3dx.mission.session import RunSetup, run_session
from p3dx.paths import fixture

matplotlib.use("Agg")

STOPS = """
name: stops
description: "a line, a stop, a line: the robots brake past the stop"
duration_s: 40
robots:
  - {name: r1, start: {x_m: 0.0, y_m: 0.0, yaw_deg: 0}}
  - {name: r2, start: {x_m: -1.0, y_m: 0.5, yaw_deg: 0}}
  - {name: r3, start: {x_m: -1.0, y_m: -0.5, yaw_deg: 0}}
reference:
  start: {x_m: 0.0, y_m: 0.0, heading_deg: 0}
  segments:
    - line: {speed_mps: 0.3, duration_s: 25}
    - hold: {duration_s: 15}
formation:
  - t_s: 0
    shape: {triangle: {l2_m: 1.1, l3_m: 1.1, theta_f_deg: 53}}
"""


@pytest.fixture(scope="module")
def stops_run(tmp_path_factory: pytest.TempPathFactory):  # -> (mission, run)
    path = tmp_path_factory.mktemp("figures") / "stops.yaml"
    path.write_text(STOPS)
    mission = load_mission(path)
    run, _ = run_session(mission, RunSetup())
    return mission, run


def _figure(mission, record, names, **kw):  # -> (fig, axes by title start)
    from p3dx.plots import figure_run

    fig = figure_run(mission, record, names, **kw)
    return fig, fig.axes


def test_the_steady_state_is_drawn_linear_and_only_where_the_metrics_count_it(
        stops_run) -> None:
    import matplotlib.pyplot as plt

    mission, run = stops_run
    metrics = mission_metrics(mission, run.record, run.names)
    fig, axes = _figure(mission, run.record, run.names)
    try:
        ax_err, ax_ss = axes[1], axes[2]
        assert ax_err.get_yscale() == "symlog" and ax_ss.get_yscale() == "linear"
        drawn = np.concatenate([np.asarray(ln.get_ydata(), float) for ln in ax_ss.get_lines()])
        drawn = drawn[np.isfinite(drawn)]
        # the report's ss max is the largest |ex| or |ey|; the panel draws the norm of the same
        # samples: at least as large, at most sqrt(2) times
        ss = metrics["ss_max_mm"]
        assert ss <= drawn.max() + 1e-9 <= ss * np.sqrt(2) + 1e-9
        assert ax_ss.get_ylim()[1] < 10 * drawn.max()  # millimetres are visible
        labels = {t.get_text() for t in ax_err.get_legend().get_texts()}
        assert {"steady state", "reference stops"} <= labels
        xy_labels = {t.get_text() for t in axes[0].get_legend().get_texts()}
        assert {"formation (robots)", "formation (desired places)", "reference"} <= xy_labels
    finally:
        plt.close(fig)


def test_a_stop_of_the_reference_is_marked_with_its_transient(stops_run) -> None:
    import matplotlib.pyplot as plt

    mission, run = stops_run
    fig, axes = _figure(mission, run.record, run.names)
    try:
        notes = [t.get_text() for t in axes[1].texts]
        assert any(n.startswith("stop at 25.0 s: braking past it") for n in notes), notes
    finally:
        plt.close(fig)


def test_from_a_log_the_stops_and_steady_windows_come_from_the_reference_point(
        stops_run) -> None:
    """A log has no mission to ask: the leader's desired place (the reference point) stops."""
    import matplotlib.pyplot as plt

    from p3dx.plots import reference_moving

    mission, run = stops_run
    truth = np.asarray(mission.reference.sample(run.record.t).moving, bool)
    guessed = reference_moving(None, run.record)
    assert np.mean(guessed == truth) > 0.99
    fig, axes = _figure(None, run.record, run.names)
    try:
        assert any(t.get_text().startswith("stop at 25.0 s") for t in axes[1].texts)
    finally:
        plt.close(fig)


def test_a_run_that_ended_early_says_so_and_a_short_one_has_no_steady_panel(stops_run) -> None:
    import dataclasses

    import matplotlib.pyplot as plt

    mission, run = stops_run
    rec = run.record
    cut = dataclasses.replace(rec, **{f.name: getattr(rec, f.name)[:120]
                                      for f in dataclasses.fields(rec)})
    fig, axes = _figure(mission, cut, run.names)
    try:
        assert "INTERRUPTED: ended at t = 11.9 s of 40 s" in axes[0].get_title()
        assert "none in this run" in axes[2].get_title()
    finally:
        plt.close(fig)
    fig, axes = _figure(mission, rec, run.names)
    try:
        assert "INTERRUPTED" not in axes[0].get_title()
    finally:
        plt.close(fig)


def test_sim_circles_end_is_the_stop_at_the_end_of_its_circle() -> None:
    """The ~40 mm at the end of sim-circle: its one turn ends at 119.68 s, 0.2 s before the
    run, and the robots brake past it (item 7 asked what it is)."""
    mission = load_mission(fixture("missions", "sim-circle.yaml"))
    t = np.arange(1195, 1200) / 10
    assert list(mission.reference.sample(t).moving) == [True, True, False, False, False]
