"""``fleet mission submit FILE`` / ``fleet mission status``: talk to the coordinator.

A mission file is a :class:`~fleet.contract.messages.FleetMission` in JSON (WGS84 positions);
``kind``, ``schema_version``, ``fleet`` (from ``--fleet``), ``mission_id`` (the file's stem)
and ``issued_at`` (now) may be left out. Submitting again with the same ``mission_id``
updates the mission (e.g. new targets): they are shared among the UAVs still flying.

Exit codes: 0 accepted / answered, 1 rejected, 2 bad file, 3 no coordinator answered.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from fleet.cli.main import EXIT_FAILED, EXIT_OK, EXIT_UNREACHABLE_SERVICE, EXIT_USAGE, help_text
from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import (
    BusError,
    add_bus_arguments,
    json_encoding,
    open_session,
    settings_from_args,
)
from fleet.contract.errors import NoAnswerError, UsageError
from fleet.contract.rejections import validation_reason

DEFAULT_TIMEOUT_S = 10.0


class CoordinatorUnreachable(NoAnswerError):
    """No coordinator answered (or it answered with an error)."""


def query(session: Any, key: str, payload: bytes | None, timeout_s: float,
          kind: str = "fleet_mission") -> bytes:
    """Ask the coordinator; a payload goes with the JSON encoding of its ``kind``."""
    replies = (session.get(key, timeout=timeout_s) if payload is None else
               session.get(key, payload=payload, timeout=timeout_s, encoding=json_encoding(kind)))
    for reply in replies:
        if reply.ok is not None:
            return bytes(reply.ok.payload.to_bytes())
        if reply.err is not None:
            raise CoordinatorUnreachable(reply.err.payload.to_string())
    raise CoordinatorUnreachable(f"no coordinator answered on {key} within {timeout_s:g} s")


class MissionFileError(UsageError):
    """A mission file that cannot be read or is not a valid fleet mission."""


def load_fleet_mission(path: Path, fleet: str) -> wire.FleetMission:
    """Read a mission file, filling in the fields an operator may leave out; raises
    :class:`MissionFileError` with one ``field: why`` line."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as error:
        raise MissionFileError(f"{path}: {error.strerror or error}") from None
    except UnicodeDecodeError:
        raise MissionFileError(f"{path}: not a text file (expected JSON)") from None
    except json.JSONDecodeError as error:
        raise MissionFileError(f"{path}: not valid JSON: {error.msg} at line {error.lineno} "
                               f"column {error.colno}") from None
    if not isinstance(data, dict):
        raise MissionFileError(f"{path}: a fleet mission file is a JSON object")
    data.setdefault("kind", "fleet_mission")
    data.setdefault("fleet", fleet)
    data.setdefault("mission_id", path.stem)
    data.setdefault("issued_at", wire.utc_now().isoformat())
    try:
        return wire.FleetMission.model_validate(data)
    except ValidationError as error:
        raise MissionFileError(f"{path}: {validation_reason(error)}") from None


def submit(session: Any, mission: wire.FleetMission,
           timeout_s: float = DEFAULT_TIMEOUT_S) -> wire.FleetMissionReply:
    raw = query(session, keys.coordinator_submit(mission.fleet), wire.to_json_bytes(mission),
                timeout_s)
    return wire.FleetMissionReply.model_validate_json(raw)


def status(session: Any, fleet: str, timeout_s: float = DEFAULT_TIMEOUT_S
           ) -> wire.CoordinatorStatus:
    raw = query(session, keys.coordinator_status(fleet), None, timeout_s)
    return wire.CoordinatorStatus.model_validate_json(raw)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser("mission", help="submit a fleet mission, show its status",
                                   description=help_text(__doc__.split("\n\n")[0]))
    sub = parser.add_subparsers(dest="mission_command", metavar="ACTION")
    p_submit = sub.add_parser("submit", help="submit (or update) a fleet mission file")
    p_submit.add_argument("file", type=Path, help="a FleetMission JSON file (docs/coordinator.md)")
    p_status = sub.add_parser("status", help="the coordinator's current allocation")
    for p in (p_submit, p_status):
        p.add_argument("--json", action="store_true", help="print the reply as JSON")
        p.add_argument("--timeout-s", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
                       help=f"seconds to wait for the coordinator (default {DEFAULT_TIMEOUT_S:g})")
        add_bus_arguments(p)
    p_submit.set_defaults(func=cmd_submit)
    p_status.set_defaults(func=cmd_status)

    def usage(_args: argparse.Namespace) -> int:
        parser.print_help()
        return EXIT_USAGE

    parser.set_defaults(func=usage)


def cmd_submit(args: argparse.Namespace) -> int:
    try:
        settings = settings_from_args(args)
        mission = load_fleet_mission(args.file, settings.fleet)
    except (MissionFileError, ValueError) as error:
        print(f"fleet mission submit: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    try:
        with open_session(settings) as session:
            reply = submit(session, mission, args.timeout_s)
    except (BusError, CoordinatorUnreachable) as error:
        print(f"fleet mission submit: {error}", file=sys.stderr)
        return EXIT_UNREACHABLE_SERVICE
    if args.json:
        print(reply.model_dump_json(indent=2))
    else:
        verdict = "accepted" if reply.accepted else "rejected"
        print(f"{reply.mission_id}: {verdict} (allocation {reply.revision}) {reply.message}")
    return EXIT_OK if reply.accepted else EXIT_FAILED


def cmd_status(args: argparse.Namespace) -> int:
    try:
        settings = settings_from_args(args)
    except ValueError as error:
        print(f"fleet mission status: {error}", file=sys.stderr)
        return EXIT_USAGE
    try:
        with open_session(settings) as session:
            st = status(session, settings.fleet, args.timeout_s)
    except (BusError, CoordinatorUnreachable) as error:
        print(f"fleet mission status: {error}", file=sys.stderr)
        return EXIT_UNREACHABLE_SERVICE
    if args.json:
        print(st.model_dump_json(indent=2))
        return EXIT_OK
    print(f"mission {st.mission_id or '-'}: allocation {st.revision} ({st.cause or '-'}), "
          f"{st.targets_done}/{st.targets_total} targets visited, objective {st.objective}")
    for u in st.uavs:
        print(f"  {u.uav_id:<12} {u.state:<9} done {len(u.done):>3}  to visit "
              f"{' '.join(u.targets) or '-'}  ({u.planned_length_m:.0f} m, "
              f"{u.planned_time_s:.0f} s planned)")
    for t in st.unassigned:
        print(f"  unassigned {t.id}: {t.reason}")
    return EXIT_OK


if __name__ == "__main__":
    from fleet.operator.commands.command import run_single

    sys.exit(run_single(register))
