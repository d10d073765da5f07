"""The operating-area check (``fleet.contract.operating_area``): validated ⇒ convertible.

Hypothesis builds messages of every contract type that carries positions, from points near the
origin, at the edge of the area, far away, near the poles and at absurd (finite) values. For
each: if the check passes, every position converts to finite local metres within its limit,
and the consumers' own conversions (the planner's problem, the vehicle's route, the
coordinator's inputs) run without raising; if it fails, some position really is unusable
(the check is not stricter than it says).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.contract import messages as wire
from fleet.contract.geodesy import GeodesyError
from fleet.contract.operating_area import FLIGHT_REACH_FACTOR, AreaCheck
from fleet.vehicle.rules import flatten
from tests.conftest import AREA_RADIUS_M, FRAME, ORIGIN

AREA = wire.OperatingArea(origin=ORIGIN, radius_m=AREA_RADIUS_M)
CHECK = AreaCheck(AREA)
NOW = wire.utc_now()


def _local(distance: float, bearing: float) -> tuple[float, float]:
    return FRAME.to_wgs84(distance * math.cos(bearing), distance * math.sin(bearing))


POINTS = st.one_of(
    st.builds(_local, st.floats(0, AREA_RADIUS_M * 3), st.floats(0, 2 * math.pi)),
    st.tuples(st.floats(-180, 180), st.floats(-90, 90)),
    st.tuples(st.floats(-1e300, 1e300), st.floats(-1e300, 1e300)),
    st.tuples(st.floats(ORIGIN[0] - 0.5, ORIGIN[0] + 0.5), st.floats(89.8, 90)),
)
IDS = st.from_regex(r"[A-Za-z][A-Za-z0-9]{0,5}", fullmatch=True)


def _targets(cls: type, draw: st.DrawFn) -> list:  # type: ignore[type-arg]
    ids = draw(st.lists(IDS, max_size=4, unique=True))
    return [cls(id=i, position=draw(POINTS)) for i in ids]


@st.composite
def missions(draw: st.DrawFn) -> wire.Mission:
    return wire.Mission(fleet="f", uav_id="u", mission_id="m", start=draw(POINTS),
                        final=draw(POINTS), targets=_targets(wire.MissionTarget, draw),
                        issued_at=NOW)


@st.composite
def paths(draw: st.DrawFn) -> wire.Path:
    legs = [wire.PathLeg(from_target=None, to_target=None,
                         waypoints=draw(st.lists(POINTS, min_size=2, max_size=4)), length_m=1.0)
            for _ in range(draw(st.integers(1, 3)))]
    escape = draw(st.none() | st.lists(POINTS, min_size=2, max_size=2))
    return wire.Path(fleet="f", uav_id="u", mission_id="m", mission_revision=0,
                     path_revision=1, map_revision=0, altitude_m=30.0, speed_m_s=5.0,
                     legs=legs, targets=_targets(wire.MissionTarget, draw), escape=escape,
                     length_m=1.0, repair=wire.RepairInfo(full_plan=True, compute_ms=0.0),
                     planned_at=NOW)


@st.composite
def telemetry(draw: st.DrawFn) -> wire.Telemetry:
    return wire.Telemetry(fleet="f", uav_id="u", seq=0, time=NOW, position=draw(POINTS),
                          alt_m=0.0, velocity_m_s=(0.0, 0.0, 0.0), state=wire.VehicleState.IDLE)


@st.composite
def fleet_missions(draw: st.DrawFn) -> wire.FleetMission:
    uavs = [wire.FleetUav(id=i, start=draw(POINTS), final=draw(st.none() | POINTS))
            for i in draw(st.lists(IDS, min_size=1, max_size=3, unique=True))]
    return wire.FleetMission(fleet="f", mission_id="m", uavs=uavs,
                             targets=_targets(wire.FleetTarget, draw), issued_at=NOW)


@st.composite
def intents(draw: st.DrawFn) -> wire.Intent:
    points = draw(st.lists(POINTS, min_size=1, max_size=4))
    return wire.Intent(fleet="f", uav_id="u", mission_id="m", path_revision=1, map_revision=0,
                       t0=NOW, vertices=[(lon, lat, 30.0, float(i))
                                         for i, (lon, lat) in enumerate(points)])


def _usable(point: tuple[float, float], limit_m: float) -> bool:
    try:
        east, north = FRAME.to_local(*point)
    except GeodesyError:
        return False
    return math.isfinite(east) and math.isfinite(north) and math.hypot(east, north) <= limit_m


def _positions(m: wire.WireModel) -> list[tuple[tuple[float, float], float]]:
    """Every position of ``m`` with its limit, listed independently of the module under test."""
    task, flight = AREA_RADIUS_M, FLIGHT_REACH_FACTOR * AREA_RADIUS_M
    if isinstance(m, wire.Mission):
        return [(m.start, task), (m.final, task), *((t.position, task) for t in m.targets)]
    if isinstance(m, wire.Path):
        return [*((t.position, task) for t in m.targets),
                *((p, flight) for leg in m.legs for p in leg.waypoints),
                *((p, flight) for p in m.escape or ())]
    if isinstance(m, wire.Telemetry):
        return [(m.position, flight)]
    if isinstance(m, wire.Intent):
        return [((lon, lat), flight) for lon, lat, _alt_m, _t_s in m.vertices]
    assert isinstance(m, wire.FleetMission)
    return [*((u.start, task) for u in m.uavs),
            *((u.final, task) for u in m.uavs if u.final is not None),
            *((t.position, task) for t in m.targets)]


def _consume(m: wire.WireModel) -> None:
    """What the roles do with a message once it passed: convert every position."""
    to_local = CHECK.frame.to_local
    if isinstance(m, wire.Path):
        flatten(m, to_local)
    for point, _limit in _positions(m):
        east, north = to_local(*point)
        assert math.isfinite(east) and math.isfinite(north)
        back = CHECK.frame.to_wgs84(east, north)
        assert all(math.isfinite(v) for v in back)


@settings(max_examples=300, deadline=None)
@given(st.one_of(missions(), paths(), telemetry(), fleet_missions(), intents()))
def test_validated_messages_are_convertible_and_rejected_ones_are_not(
        message: wire.WireModel) -> None:
    problems = CHECK.problems(message)
    usable = [_usable(point, limit) for point, limit in _positions(message)]
    assert len(problems) == usable.count(False)
    if not problems:
        _consume(message)


def test_every_position_bearing_message_type_is_checked() -> None:
    far = (100.0, 48.0)
    examples: list[wire.WireModel] = [
        wire.Mission(fleet="f", uav_id="u", mission_id="m", start=far, final=ORIGIN,
                     issued_at=NOW),
        wire.Telemetry(fleet="f", uav_id="u", seq=0, time=NOW, position=far, alt_m=0.0,
                       velocity_m_s=(0.0, 0.0, 0.0), state=wire.VehicleState.IDLE),
        wire.FleetMission(fleet="f", mission_id="m", uavs=[wire.FleetUav(id="u", start=far)],
                          issued_at=NOW),
        wire.Intent(fleet="f", uav_id="u", mission_id="m", path_revision=1, map_revision=0,
                    t0=NOW, vertices=[(*ORIGIN, 30.0, 0.0), (*far, 30.0, 10.0)]),
    ]
    twins: dict[type, dict[str, object]] = {
        wire.Mission: {"start": ORIGIN},
        wire.Telemetry: {"position": ORIGIN},
        wire.FleetMission: {"uavs": [wire.FleetUav(id="u", start=ORIGIN)]},
        wire.Intent: {"vertices": [(*ORIGIN, 30.0, 0.0), (*FRAME.to_wgs84(500.0, 0.0), 30.0,
                                                           10.0)]},
    }
    for message in examples:
        assert CHECK.problem(message) is not None, type(message).__name__
        twin = message.model_copy(update=twins[type(message)])
        assert CHECK.problem(twin) is None, type(message).__name__
    intent = examples[-1]
    assert CHECK.problem(intent) is not None and "vertices[1]" in CHECK.problem(intent)


EXAMPLES = sorted((Path(__file__).parent / "contract_examples").glob("*.json"))


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.stem)
def test_every_contract_example_passes_the_check_or_has_no_positions(example: Path) -> None:
    """Every message type: its example (positions near the example origin) passes an area
    about that origin and converts; moved 40 degrees of longitude away, a message that
    carries positions fails, one that carries none still passes."""
    message = wire.parse_message(example.read_bytes())
    positions = _positions(message) if isinstance(
        message, (wire.Mission, wire.Path, wire.Telemetry, wire.FleetMission, wire.Intent)
    ) else []
    near = AreaCheck(wire.OperatingArea(origin=positions[0][0] if positions else ORIGIN,
                                        radius_m=50_000.0))
    assert near.problems(message) == []
    far = AreaCheck(wire.OperatingArea(origin=((positions[0][0][0] if positions else 0.0)
                                               + 40.0, 0.0), radius_m=50_000.0))
    assert bool(far.problems(message)) == bool(positions)
