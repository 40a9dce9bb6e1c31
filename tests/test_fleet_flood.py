"""A flood of rejected messages does not flood the daemon's log (issue 18): before, every one
was a record (5,000 malformed messages a second from an authenticated peer: the MCAP grew
0.5 GB an hour). Now the first of each reason per second is logged in full and the others
are summed up once per second; every one is still counted."""

from __future__ import annotations

import json
import time
from pathlib import Path

from fleet_helpers import FakeBus, FakeRobot, make_daemon

from p3dx import fleet as FL
from p3dx.fleet.rejections import WINDOW_S, RejectionLog


def test_the_first_of_each_reason_per_window_in_full_the_others_summed_up() -> None:
    r = RejectionLog(window_s=1.0)
    assert r.add("malformed", 10.0) == (True, None)
    assert r.add("malformed", 10.1) == (False, None)
    assert r.add("schema", 10.2) == (True, None)
    assert r.add("malformed", 10.3) == (False, None)
    assert r.flush(10.9) is None  # the window is not over
    full, summary = r.add("malformed", 11.05)
    assert full and summary == {"t0": 10.0, "window_s": 1.05, "suppressed": {"malformed": 2},
                                "total": 2}
    assert r.flush(12.1) is None  # one of a reason only: logged in full, nothing to sum
    r.add("auth", 13.0)
    r.add("auth", 13.1)
    assert r.flush(13.2, final=True)["suppressed"] == {"auth": 1}


def test_a_flood_of_malformed_messages_leaves_a_log_of_a_few_records(tmp_path: Path) -> None:
    from p3dx.fleet.daemon import Daemon
    from p3dx.log import LogWriter, read

    template, _, _ = make_daemon("r2")
    template.close()
    path = tmp_path / "r2.mcap"
    d = Daemon(template.cfg)
    d.writer = LogWriter(str(path))  # what start() opens from its log_file
    d.attach(FakeRobot(), FakeBus())
    n = 5000
    junk = [b"\xff not json", json.dumps({"v": 1, "type": "estop"}).encode(),
            json.dumps({"v": FL.VERSION, "type": "nope"}).encode()]
    started = time.monotonic()
    for i in range(n):
        d.on_control(junk[i % 3], "p3dx/f/mission", time.time())
    spent = time.monotonic() - started
    assert d.counters.total_rejected == n
    d.close()
    records = list(read(path))
    full = [r for r in records if r.topic == "/fleet/rejected"]
    summaries = [r.data for r in records if r.topic == "/fleet/rejected/summary"]
    windows = spent / WINDOW_S + 2
    assert len(full) <= 3 * windows, (len(full), spent)
    assert {r.data["reason"] for r in full} == {"malformed", "version", "schema"}
    assert len(full) + sum(s["total"] for s in summaries) == n
    assert len(summaries) <= windows
