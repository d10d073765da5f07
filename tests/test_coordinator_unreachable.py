"""The coordinator without the bus: a flying UAV whose vehicle fell silent is unreachable, not
lost, until its endurance would be spent — whichever host its planner is on; on the ground, it
is lost after the grace; coming back, nothing is flown twice."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.services.allocation import SearchLimits
from fleet.services.coordinator import CoordinatorCore

DET = SearchLimits(time_limit_s=1.0, metaheuristic="greedy_descent")
FRAME = LocalFrame.at((11.0, 48.0))
T0 = datetime(2026, 1, 1, tzinfo=UTC)
PTS = [("A1", (0.0, 100.0)), ("A2", (0.0, 200.0)), ("B1", (900.0, 100.0))]


def _core(endurance_s: float | None = None) -> CoordinatorCore:
    """UAV ``a`` (with ``endurance_s``) gets A1, A2; ``b`` (no limit) gets B1."""
    core = CoordinatorCore("f", FRAME, limits=DET, wall=lambda: T0)
    for uav in ("a", "b"):
        core.on_alive(uav, True, 0.0)
    fm = wire.FleetMission(
        fleet="f", mission_id="m",
        uavs=[wire.FleetUav(id="a", start=FRAME.to_wgs84(0.0, 0.0), endurance_s=endurance_s),
              wire.FleetUav(id="b", start=FRAME.to_wgs84(900.0, 0.0))],
        targets=[wire.FleetTarget(id=t, position=FRAME.to_wgs84(*xy)) for t, xy in PTS],
        issued_at=T0)
    assert core.submit(fm).accepted
    first = {m.uav_id: [t.id for t in m.targets] for m in core.reallocate()}
    assert sorted(first["a"]) == ["A1", "A2"] and first["b"] == ["B1"]
    return core


def _flying(core: CoordinatorCore, uav: str, at_s: float, done: list[str],
            xy: tuple[float, float] = (0.0, 50.0)) -> None:
    core.on_telemetry(wire.Telemetry(
        fleet="f", uav_id=uav, seq=int(at_s * 10), time=T0 + timedelta(seconds=at_s),
        position=FRAME.to_wgs84(*xy), alt_m=50.0, velocity_m_s=(0.0, 5.0, 0.0),
        state=wire.VehicleState.EN_ROUTE, mission_id=f"m-{uav}", targets_done=done))


def _states(core: CoordinatorCore) -> dict[str, str]:
    return {u.uav_id: u.state for u in core.status().uavs}


def test_a_flying_uav_cut_off_with_its_planner_is_unreachable_until_its_endurance_is_spent(
        ) -> None:
    core = _core(endurance_s=100.0)
    _flying(core, "a", 0.0, [])
    _flying(core, "a", 40.0, ["A1"])  # 40 s flown: 60 s of endurance left
    core.on_alive("a", False, 50.0)
    core.check_lost(60.0, 5.0)
    assert _states(core)["a"] == "unreachable"
    assert core.reallocate() == []  # its targets stay its own
    core.check_lost(50.0 + 59.0, 5.0)
    assert _states(core)["a"] == "unreachable" and core.reallocate() == []
    core.check_lost(50.0 + 60.0, 5.0)  # silent beyond what it could still fly
    assert _states(core)["a"] == "lost"
    again = {m.uav_id: [t.id for t in m.targets] for m in core.reallocate()}
    assert again["a"] == ["A1"] and sorted(again["b"]) == ["A2", "B1"]
    assert "beyond its endurance" in core.status().cause


def test_the_valid_twin_a_uav_on_the_ground_whose_vehicle_is_gone_is_lost_after_the_grace(
        ) -> None:
    core = _core(endurance_s=100.0)
    core.on_telemetry(wire.Telemetry(
        fleet="f", uav_id="a", seq=1, time=T0, position=FRAME.to_wgs84(0.0, 0.0), alt_m=0.0,
        velocity_m_s=(0.0, 0.0, 0.0), state=wire.VehicleState.IDLE, mission_id="m-a"))
    core.on_alive("a", False, 10.0)  # not in the air: nothing flies on without it
    core.check_lost(14.9, 5.0)
    assert _states(core)["a"] == "available"
    core.check_lost(15.0, 5.0)
    assert _states(core)["a"] == "lost"
    assert {m.uav_id for m in core.reallocate()} == {"a", "b"}


def test_a_flying_uav_whose_planner_still_answers_is_unreachable_too() -> None:
    """The planner on the ground host answers while its UAV is cut off: that the planner is
    there says nothing of the vehicle, so the rule is the vehicle's alone."""
    core = _core(endurance_s=100.0)
    _flying(core, "a", 0.0, [])
    core.on_alive("a", False, 10.0)  # only the vehicle fell silent
    core.check_lost(15.0, 5.0)
    assert _states(core)["a"] == "unreachable" and core.reallocate() == []
    core.check_lost(10.0 + 100.0, 5.0)  # its whole endurance: silent beyond it
    assert _states(core)["a"] == "lost"


def test_without_endurance_or_range_the_unreachable_time_is_bounded() -> None:
    core = _core()
    _flying(core, "a", 0.0, [])
    core.on_alive("a", False, 0.0)
    core.check_lost(29.0, 5.0, unreachable_max_s=30.0)
    assert _states(core)["a"] == "unreachable"
    core.check_lost(30.0, 5.0, unreachable_max_s=30.0)
    assert _states(core)["a"] == "lost"


def test_an_unreachable_uav_that_comes_back_keeps_flying_its_targets_none_twice() -> None:
    core = _core(endurance_s=1000.0)
    _flying(core, "a", 0.0, [])
    core.on_alive("a", False, 10.0)
    core.check_lost(30.0, 5.0)
    assert _states(core)["a"] == "unreachable" and core.reallocate() == []
    # back, having visited A1 and A2 while cut off: facts from its telemetry
    core.on_alive("a", True, 40.0)
    _flying(core, "a", 40.0, ["A1", "A2"])
    assert _states(core)["a"] == "flying"
    assert core.done == {"A1": "a", "A2": "a"}
    core.reallocate()  # "a is back" does not apply: it never was lost
    owners = [t for u in core.status().uavs for t in u.targets]
    assert owners == ["B1"]  # nobody is sent to A1 or A2 again


def test_a_lost_uav_coming_back_gives_up_what_another_visited() -> None:
    """Re-shared after its endurance, then back: a target visited by the other UAV is taken
    from it; what it visited itself while silent is taken from the other."""
    core = _core(endurance_s=50.0)
    _flying(core, "a", 0.0, [])
    core.on_alive("a", False, 0.0)
    core.check_lost(49.0, 5.0)
    assert _states(core)["a"] == "unreachable"
    core.check_lost(50.0, 5.0)
    assert _states(core)["a"] == "lost"
    shared = {m.uav_id: [t.id for t in m.targets] for m in core.reallocate()}
    assert sorted(shared["b"]) == ["A1", "A2", "B1"]
    core.on_progress(wire.Progress(fleet="f", uav_id="b", time=T0, mission_id="m-b",
                                   event="target_reached", target_id="A2"))
    core.on_alive("a", True, 60.0)
    _flying(core, "a", 30.0, ["A1"])  # it had reached A1 after all (30 s of flight seen)
    core.reallocate()
    assert core.done == {"A2": "b", "A1": "a"}
    owners = [t for u in core.status().uavs for t in u.targets]
    assert sorted(owners) == ["B1"]  # each remaining target once, nothing visited again
