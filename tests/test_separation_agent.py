"""The planner agent's separation side (agents.planner.separation), without the bus."""

from __future__ import annotations

import math
from datetime import UTC, datetime

import pytest
from pydantic import ValidationError

import planner_core as pc
from agents.planner.separation import SeparationAgent, intent_trajectory
from fleet.contract import messages as wire
from tests.conftest import FRAME

NOW = 1_800_000_000.0


def mission(uav: str, a: tuple[float, float], b: tuple[float, float],
            priority: int = 0) -> wire.Mission:
    return wire.Mission(fleet="f", uav_id=uav, mission_id=f"m-{uav}", start=FRAME.to_wgs84(*a),
                        final=FRAME.to_wgs84(*b), altitude_m=50.0, speed_m_s=10.0,
                        priority=priority, issued_at=datetime.now(UTC))


def publish(agent: SeparationAgent, m: wire.Mission, revision: int,
            zones: tuple[pc.Zone, ...] = (), flying: bool = False) -> tuple[wire.Path,
                                                                            wire.Intent]:
    """Plan ``m`` around ``zones`` as the planner would and hand the path to ``agent``."""
    plan = pc.plan(pc.Problem(FRAME.to_local(*m.start), FRAME.to_local(*m.final), zones=zones,
                              altitude_m=m.altitude_m))
    legs = [wire.PathLeg(from_target=None, to_target=None,
                         waypoints=[FRAME.to_wgs84(*p) for p in leg.waypoints],
                         length_m=leg.length) for leg in plan.legs]
    path = wire.Path(fleet="f", uav_id=m.uav_id, mission_id=m.mission_id, mission_revision=0,
                     path_revision=revision, map_revision=0, altitude_m=m.altitude_m,
                     speed_m_s=m.speed_m_s, legs=legs, targets=[], length_m=plan.length,
                     repair=wire.RepairInfo(full_plan=True, compute_ms=0.0),
                     planned_at=datetime.now(UTC))
    return agent.apply(path, plan, m, flying=flying)


def agent(uav: str) -> SeparationAgent:
    return SeparationAgent("f", uav, FRAME, wire.SeparationMinima(), wall_clock=lambda: NOW)


def test_the_lower_priority_planner_resolves_and_publishes_a_clear_intent():
    one, two = agent("uav1"), agent("uav2")
    _, i1 = publish(one, mission("uav1", (-600, 0), (600, 0)), 10)
    assert i1.resolution.method == "none"
    assert not two.on_intent(i1)  # uav2 has no intent yet: nothing to redo
    path2, i2 = publish(two, mission("uav2", (0, -600), (0, 600)), 11)
    assert i2.resolution.against == ["uav1"]
    assert i2.resolution.method in ("level", "delay", "reroute")
    assert path2.path_revision == i2.path_revision
    if i2.resolution.method == "level":
        assert path2.altitude_m != 50.0
    if i2.resolution.method == "delay":
        assert path2.holds and path2.holds[0].until.timestamp() > NOW
    # uav1 hears uav2's intent: lower priority, never a reason to change
    assert not one.on_intent(i2)
    assert one.stats.conflicts_found == 0 and two.stats.conflicts_found == 1
    # the published intent's trajectory round-trips through the wire (lon/lat) form
    t = intent_trajectory(i2, FRAME)
    assert t.t_start == pytest.approx(i2.t0.timestamp())


def test_a_new_conflicting_higher_intent_asks_for_a_replan_and_a_clear_one_does_not():
    one, two = agent("uav1"), agent("uav2")
    publish(two, mission("uav2", (0, -600), (0, 600)), 5)  # uav2 first, alone: no conflict
    _, clear_one = publish(one, mission("uav1", (-600, 900), (600, 900)), 6)  # far north
    assert not two.on_intent(clear_one)  # the valid twin: no conflict, nothing to redo
    _, crossing = publish(agent("uav1"), mission("uav1", (-600, 0), (600, 0)), 7)
    assert two.on_intent(crossing)  # above uav2 and across its intent: re-plan
    assert not two.on_intent(crossing)  # the same revision again: ignored
    stale = crossing.model_copy(update={"path_revision": 3})
    assert not two.on_intent(stale)  # older than the one held


def test_intents_from_another_fleet_or_malformed_are_not_taken():
    two = agent("uav2")
    _, mine = publish(agent("uav1"), mission("uav1", (-600, 0), (600, 0)), 7)
    other_fleet = mine.model_copy(update={"fleet": "g"})
    assert not two.on_intent(other_fleet) and "uav1" not in two.others
    with pytest.raises(ValidationError):
        wire.Intent.model_validate({**mine.model_dump(), "vertices": []})
    assert not two.on_intent(mine) and "uav1" in two.others  # the valid twin is stored


@pytest.mark.parametrize("levels", [False, True])
def test_a_flying_uav_with_no_option_publishes_a_hold_where_it_is(levels):
    """uav2 is in the air in a walled room whose only way out is a corridor uav1 crawls
    through for ~700 s (more than any delay tried): with no other level it publishes a hold
    at its position (leg 0) until uav1 has passed, at its level; the valid twin, with levels
    free, changes level and holds nowhere."""
    from tests.test_deconflict import ROOMS
    one = agent("uav1")
    slow = mission("uav1", (-700, 0), (700, 0)).model_copy(update={"speed_m_s": 2.0})
    _, i1 = publish(one, slow, 3, ROOMS, flying=False)
    bounds = {} if levels else {"min_alt_m": 50.0, "max_alt_m": 50.0}
    two = SeparationAgent("f", "uav2", FRAME, wire.SeparationMinima(), wall_clock=lambda: NOW,
                          **bounds)  # type: ignore[arg-type]
    two.on_telemetry(wire.Telemetry(fleet="f", uav_id="uav2", seq=1, time=datetime.now(UTC),
                                    position=FRAME.to_wgs84(900, 0), alt_m=50.0,
                                    velocity_m_s=(0.0, 0.0, 0.0),
                                    state=wire.VehicleState.EN_ROUTE))
    two.on_intent(i1)
    path2, i2 = publish(two, mission("uav2", (900, 0), (-900, 0)), 4, ROOMS, flying=True)
    assert i2.resolution.against == ["uav1"] and i2.resolution.remaining == []
    if levels:
        assert i2.resolution.method == "level" and path2.holds == []
        assert path2.altitude_m != 50.0
        return
    assert i2.resolution.method == "hold" and path2.altitude_m == 50.0
    (hold,) = path2.holds
    arrive = intent_trajectory(i1, FRAME).points[-2, 0]  # uav1 over its final point
    assert hold.leg == 0 and hold.until.timestamp() > arrive
    assert hold.wait_s == pytest.approx(hold.until.timestamp() - NOW)
    assert two.stats.resolved == {"hold": 1} and two.stats.unresolved == 0


def _sample(uav: str, seq: int, at: float, xy: tuple[float, float], alt: float) -> wire.Telemetry:
    return wire.Telemetry(fleet="f", uav_id=uav, seq=seq, time=datetime.fromtimestamp(at, UTC),
                          position=FRAME.to_wgs84(*xy), alt_m=alt, velocity_m_s=(0.0, 0.0, 0.0),
                          state=wire.VehicleState.EN_ROUTE)


@pytest.mark.parametrize("off_m", [0.0, 40.0])
def test_conformance_of_the_telemetry_to_the_current_intent(off_m):
    """Telemetry along the intent at its times conforms (0 m, 0 s); the non-conforming twin
    flies 40 m north of the path at the intent's times: 40 m off the path and off the 4-D
    position. A new intent starts the measure again; `fleet status` shows it."""
    from fleet.operator.commands.status_cmd import _conformance_text, _separation

    one = agent("uav1")
    one.accel_m_s2 = math.inf  # constant-speed intent: the 40 m twin's known geometry below
    assert one.conformance() is None  # no intent yet
    _, i1 = publish(one, mission("uav1", (-600, 0), (600, 0)), 9)
    traj = intent_trajectory(i1, FRAME)
    one.on_telemetry(_sample("uav1", 0, NOW - 5.0, (-600, 0), 0.0))  # before it: not counted
    for k, (t, x, y, z) in enumerate(traj.points):
        one.on_telemetry(_sample("uav1", k + 1, float(t), (float(x), float(y) + (
            off_m if 0 < k < len(traj.points) - 1 else 0.0)), float(z)))
    c = one.conformance()
    assert c is not None and c.path_revision == 9
    assert c.horizontal_m == pytest.approx(off_m, abs=1e-3)
    assert c.at_time_m == pytest.approx(off_m, abs=1e-3)
    # off the schedule: on the path 0 s; 40 m off it, the track is closest to the top of the
    # climb (and the last waypoint) where it is on the ground there: the climb's 50/3 s away
    assert c.time_s == pytest.approx(0.0 if off_m == 0 else 50.0 / 3.0, abs=1e-3)
    assert c.vertical_m == pytest.approx(0.0, abs=1e-3)
    assert c.flown_s == pytest.approx(traj.t_end - traj.t_start, abs=1e-3)
    status = wire.PlannerStatus(fleet="f", uav_id="uav1", state="planned", map_revision=0,
                                uptime_s=1.0,
                                conformance=c)
    text = _conformance_text({"separation": _separation(status)})
    assert f"off the path {off_m:.1f} m" in text and "intent r9" in text
    # a new intent: measured afresh
    publish(one, mission("uav1", (-600, 0), (600, 0)), 10)
    assert one.conformance() is None
