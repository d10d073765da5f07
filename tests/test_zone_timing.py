"""Known zones active by the UAV's own clock (fleet.contract.zone_timing): pure, time is an
argument."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

from fleet.contract.messages import Zone
from fleet.contract.zone_timing import active_by_own_clock, next_change

T0 = datetime(2026, 6, 1, 12, 0, tzinfo=UTC)


def _zone(zone_id: str, start_s: float | None = None, end_s: float | None = None) -> Zone:
    validity = {}
    if start_s is not None:
        validity["start"] = (T0 + timedelta(seconds=start_s)).isoformat()
    if end_s is not None:
        validity["end"] = (T0 + timedelta(seconds=end_s)).isoformat()
    return Zone.model_validate({"id": zone_id, "geometry": {
        "type": "Circle", "center": [11.0, 48.0], "radius_m": 10},
        **({"validity": validity} if validity else {})})


def test_a_zone_counts_as_active_from_the_margin_before_its_window_to_its_end() -> None:
    zones = {"later": _zone("later", 30.0, 90.0)}
    at = lambda s: active_by_own_clock(zones, (), T0 + timedelta(seconds=s))  # noqa: E731
    assert at(0.0) == frozenset()  # the valid twin: not yet
    assert at(28.9) == frozenset()
    assert at(29.0) == {"later"}  # 1 s early: clock skew
    assert at(30.0) == {"later"} and at(89.9) == {"later"}
    assert at(90.0) == frozenset()  # closed


def test_the_service_active_set_always_counts() -> None:
    zones = {"always": _zone("always"), "closed": _zone("closed", -60.0, -30.0)}
    assert active_by_own_clock(zones, ["always"], T0) == {"always"}
    assert active_by_own_clock(zones, ["always", "closed"], T0) == {"always", "closed"}


def test_next_change_is_the_early_opening_then_the_close() -> None:
    zones = {"later": _zone("later", 30.0, 90.0), "plain": _zone("plain")}
    assert next_change(zones, T0) == T0 + timedelta(seconds=29.0)
    assert next_change(zones, T0 + timedelta(seconds=29.0)) == T0 + timedelta(seconds=30.0)
    after = next_change(zones, T0 + timedelta(seconds=30.0))
    assert after == T0 + timedelta(seconds=89.0)  # (no change there: re-evaluated anyway)
    assert next_change(zones, T0 + timedelta(seconds=89.0)) == T0 + timedelta(seconds=90.0)
    assert next_change(zones, T0 + timedelta(seconds=90.0)) is None
    assert next_change({"plain": _zone("plain")}, T0) is None
