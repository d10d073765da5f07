"""Batch semantics of an edit request, in-process: atomic, sequential, net effect only."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.contract.messages import (
    AddOp,
    EditOp,
    EditRequest,
    OperatingArea,
    Rejection,
    RemoveOp,
    ReplaceOp,
    Zone,
)
from fleet.services.zone_validation import apply_request
from tests.conftest import AREA_RADIUS_M, ORIGIN, circle_zone

AREA = OperatingArea(origin=ORIGIN, radius_m=AREA_RADIUS_M)
BASE = {zone.id: zone for zone in (circle_zone("a"), circle_zone("b", 500))}


def test_add_then_remove_in_one_batch_has_no_net_zone() -> None:
    touched = apply_request(BASE, EditRequest(ops=[AddOp(zone=circle_zone("n")),
                                                   RemoveOp(zone_id="n")]), AREA)
    assert touched == {"n": None}
    assert BASE.keys() == {"a", "b"}  # the input is never modified


def test_remove_then_add_again_is_an_upsert() -> None:
    new_b = circle_zone("b", 900)
    touched = apply_request(BASE, EditRequest(ops=[RemoveOp(zone_id="b"), AddOp(zone=new_b)]),
                            AREA)
    assert touched == {"b": new_b}


def _reference(zones: dict[str, Zone], ops: list[EditOp]) -> dict[str, Zone] | None:
    """Sequential application on a plain dict; None if some op is invalid."""
    result = dict(zones)
    for op in ops:
        if op.op == "remove":
            if op.zone_id not in result:
                return None
            del result[op.zone_id]
        elif (op.op == "add") == (op.zone.id in result):
            return None
        else:
            result[op.zone.id] = op.zone
    return result


IDS = st.sampled_from(["a", "b", "c", "d"])
OPS = st.one_of(
    st.builds(lambda i, r: AddOp(zone=circle_zone(i, radius_m=r)), IDS, st.sampled_from([5, 9])),
    st.builds(lambda i, r: ReplaceOp(zone=circle_zone(i, radius_m=r)), IDS,
              st.sampled_from([5, 9])),
    st.builds(lambda i: RemoveOp(zone_id=i), IDS),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(OPS, min_size=1, max_size=8))
def test_batch_is_all_or_nothing_and_matches_sequential_application(ops: list[EditOp]) -> None:
    outcome = apply_request(BASE, EditRequest(ops=ops), AREA)
    expected = _reference(BASE, ops)
    if expected is None:
        assert isinstance(outcome, Rejection)
        return
    assert not isinstance(outcome, Rejection)
    after = dict(BASE)
    for zone_id, zone in outcome.items():
        if zone is None:
            after.pop(zone_id, None)
        else:
            after[zone_id] = zone
    assert after == expected
