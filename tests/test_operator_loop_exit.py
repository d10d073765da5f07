"""``fleet up`` exits 1 when the run's independent check finds a zone incursion, even if every
mission completed (``up_cmd.exit_code``, the decision ``run_fleet`` returns).

No mechanism of a real fleet makes a UAV enter a zone it knew of in time (the vehicles hold
instead, and the check forgives the time to learn and brake), so the incursion comes from the
check itself, on what it reads in a real run directory: the map service's SQLite journal (an
operator zone) and a UAV's track log crossing it. Exact shapely geometry."""

from __future__ import annotations

from pathlib import Path

from fleet.operator.commands.up_cmd import exit_code
from tests.test_operator_report import _run, _track, _zone


def test_an_incursion_fails_the_run_even_with_every_mission_complete(tmp_path: Path) -> None:
    run, journal, start = _run(tmp_path)
    t0 = run.t0
    journal.commit(start + 10.0, upserted=[_zone(run.frame, "stadium", (560, 450), 40)],
                   activated=["stadium"])
    for view in run.views.values():
        view.complete = True
    # Straight through the stadium 5 s after it opened (the grace at x1 is 4 s).
    _track(run, "uav1", [(t0 + 15.0, 460, 450), (t0 + 16.0, 660, 450)])
    summary = run.summary(1.0)
    assert summary["missions_completed"] == summary["uavs"] == len(run.views)
    assert summary["incursions"] == 1
    assert summary["incursion_details"][0]["uav"] == "uav1"
    assert exit_code(summary, "") == 1
    # The valid twin: the same run, the track passing 10 m beside the stadium: exit 0.
    _track(run, "uav1", [(t0 + 15.0, 460, 500), (t0 + 16.0, 660, 500)])
    summary = run.summary(1.0)
    assert summary["incursions"] == 0 and exit_code(summary, "") == 0
    # And a stop signal still fails an otherwise clean run.
    assert exit_code(summary, "SIGTERM") == 1
