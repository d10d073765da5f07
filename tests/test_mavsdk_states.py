"""The MAVSDK agent's state machines (``fleet.vehicle.states``), in process and fast:
every legal (state, event) pair makes its transition (logged, reported once), every other
pair is refused (logged, counted, reported, the state unchanged, nothing raised), each
refusal with its valid twin (the same event from a state where the table has it)."""

from __future__ import annotations

import enum
import itertools
import json
import logging

import pytest

from fleet.vehicle.agent import Options, VehicleAgent
from fleet.vehicle.fake import FakeDriver
from fleet.vehicle.states import (
    LINK_TRANSITIONS,
    TRANSITIONS,
    Event,
    LinkEvent,
    LinkPhase,
    Machine,
    Phase,
)

TABLES: list[tuple[str, dict[tuple[enum.Enum, enum.Enum], enum.Enum], type[enum.Enum],
                   type[enum.Enum]]] = [
    ("phase", TRANSITIONS, Phase, Event),  # type: ignore[list-item]
    ("link", LINK_TRANSITIONS, LinkPhase, LinkEvent),  # type: ignore[list-item]
]


def _pairs(legal: bool) -> list[tuple[str, enum.Enum, enum.Enum]]:
    out = []
    for name, table, states, events in TABLES:
        for state, event in itertools.product(states, events):
            if ((state, event) in table) == legal:
                out.append((name, state, event))
    return out


def _table(name: str) -> dict[tuple[enum.Enum, enum.Enum], enum.Enum]:
    return next(t for n, t, _s, _e in TABLES if n == name)


def _machine(name: str, start: enum.Enum) -> tuple[Machine[enum.Enum, enum.Enum], list[tuple]]:
    table = _table(name)
    seen: list[tuple] = []
    m: Machine[enum.Enum, enum.Enum] = Machine(
        name, table, start, lambda a, e, b, why: seen.append(("moved", a, e, b)),
        lambda a, e, why: seen.append(("refused", a, e)))
    return m, seen


@pytest.mark.parametrize(("name", "state", "event"), _pairs(legal=True),
                         ids=lambda v: getattr(v, "value", v))
def test_each_legal_transition(name: str, state: enum.Enum, event: enum.Enum,
                               caplog: pytest.LogCaptureFixture) -> None:
    m, seen = _machine(name, state)
    target = _table(name)[(state, event)]
    with caplog.at_level(logging.DEBUG, logger="fleet.vehicle.agent"):
        assert m.fire(event, "test")
    assert m.state is target and not m.refusals
    if target is state:  # a stay: nothing changes, nothing reported
        assert seen == [] and m.history == []
    else:  # one INFO line: machine, from, event, to
        assert seen == [("moved", state, event, target)]
        lines = [r.getMessage() for r in caplog.records if r.levelno == logging.INFO]
        assert lines == [f"{name}: {state.value} --{event.value}--> {target.value}: test"]


@pytest.mark.parametrize(("name", "state", "event"), _pairs(legal=False),
                         ids=lambda v: getattr(v, "value", v))
def test_each_illegal_transition_is_refused_with_its_twin(
        name: str, state: enum.Enum, event: enum.Enum,
        caplog: pytest.LogCaptureFixture) -> None:
    m, seen = _machine(name, state)
    with caplog.at_level(logging.INFO, logger="fleet.vehicle.agent"):
        assert not m.fire(event, "test")  # refused, never raised
    assert m.state is state and m.history == []
    assert m.refusals == [(state, event, "test")] and seen == [("refused", state, event)]
    assert [r.levelno for r in caplog.records] == [logging.ERROR]
    # the valid twin: the same event from a state where the table has it
    table = _table(name)
    legal_from = [s for (s, e) in table if e is event]
    assert legal_from, f"{event} is never legal: a dead event"
    twin, _ = _machine(name, legal_from[0])
    assert twin.fire(event, "twin") and twin.state is table[(legal_from[0], event)]


def test_every_state_is_reachable_and_can_leave() -> None:
    for _name, table, states, _events in TABLES:
        targets = set(table.values())
        sources = {s for s, _e in table}
        start = next(iter(states))  # the first state is the start state
        assert targets | {start} == set(states)
        assert sources == set(states)


def test_the_agent_reports_a_refusal_and_keeps_its_phase(
        capsys: pytest.CaptureFixture[str]) -> None:
    """The agent's machine prints ``phase`` on a transition, ``error`` on a refusal."""
    node = VehicleAgent(None, "f", "u", Options(), FakeDriver((11.0, 48.0)))  # type: ignore[arg-type]
    assert not node.machine.fire(Event.RESUME, "nothing is held")
    assert node.phase is Phase.IDLE
    assert node.machine.fire(Event.TAKEOFF, "path 1")  # the valid twin
    events = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert events[0]["event"] == "error" and "resume" in events[0]["reason"]
    assert events[1] == {"event": "phase", "old": "idle", "new": "taking_off",
                         "on": "takeoff", "why": "path 1"}
    assert node.link_machine.state is LinkPhase.CONNECTING
