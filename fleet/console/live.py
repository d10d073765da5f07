"""The console's side of the bus: follows a live fleet into a :class:`ConsoleState`, sends edits
and fleet missions.

Everything goes through the contract: the zone set through :class:`MapSubscriber`, edits and
the operating area through :class:`MapClient`, a mission file through ``fleet mission submit``'s
own reading and submit path (``fleet.operator.commands.mission_cmd``), and the per-UAV topics
(``telemetry``, ``progress``, ``path``) and the coordinator's allocation with their wire models.
A message that does not parse is logged and dropped; nothing on the bus can stop the console.
"""

from __future__ import annotations

import logging
import re
import tempfile
import threading
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh
from pydantic import ValidationError
from zenoh import ext

from fleet.console.state import ConsoleState
from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.zone_formats import ZoneFormatError, read_zone_file
from fleet.services.map_client import (
    MapClient,
    MapServiceError,
    MapServiceUnreachable,
    MapSubscriber,
)

log = logging.getLogger("fleet.console")


class EditRefused(ValueError):
    """An edit from the page that is not a valid edit request (never sent to the service)."""


def edit_request(message: dict[str, Any], operator: str) -> wire.EditRequest:
    """The page's ``{"type": "edit", "request_id", "ops"}`` as a wire edit request.

    The request id carries the operator's name (``console:<operator>:<id>``), so the map
    service's journal records who made each edit.
    """
    page_id = str(message.get("request_id") or uuid.uuid4().hex)[:64]
    try:
        return wire.EditRequest.model_validate(
            {"request_id": f"console:{operator}:{page_id}", "ops": message.get("ops")})
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise EditRefused(f"{where}: {first['msg']}") from error


def reply_json(reply: wire.EditReply, page_request_id: str) -> dict[str, Any]:
    return {"type": "reply", "request_id": page_request_id, "accepted": reply.accepted,
            "revision": reply.revision,
            "rejection": reply.rejection.model_dump(mode="json") if reply.rejection else None}


def error_reply(page_request_id: str, code: str, message: str) -> dict[str, Any]:
    return {"type": "reply", "request_id": page_request_id, "accepted": False,
            "revision": None, "rejection": {"code": code, "message": message}}


class LiveFeed:
    """Subscribes a session to one fleet and feeds ``state``; :meth:`edit` forwards edits."""

    def __init__(self, session: zenoh.Session, fleet: str, state: ConsoleState,
                 operator: str = "operator", credential_operator: str = "") -> None:
        self.session = session
        self.fleet = keys.check_chunk(fleet)
        self.state = state
        self.operator = keys.check_chunk(operator)
        # on a secured bus, edits go on the credential's own edit key (map/edit/<name>), the
        # only one its ACL lets it query; the journal then names the authenticated operator
        self.client = MapClient(session, fleet, operator=credential_operator)
        self._map = MapSubscriber(session, fleet, on_update=lambda s, _c: state.on_map(s))
        self._declared: list[Any] = []
        self._stop = threading.Event()
        self._area_thread = threading.Thread(target=self._wait_area, name="console-area",
                                             daemon=True)

    def _handler(self, cls: type[wire.WireModel],
                 feed: Callable[[Any], None]) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = cls.model_validate_json(sample.payload.to_bytes())
            except ValidationError:
                log.warning("ignoring a malformed %s on %s", cls.__name__, sample.key_expr)
                return
            if getattr(message, "fleet", self.fleet) != self.fleet:
                return
            try:
                feed(message)
            except Exception:
                log.exception("console state failed on a %s", cls.__name__)
        return on_sample

    def start(self) -> LiveFeed:
        s = self.session
        self._declared = [
            s.declare_subscriber(keys.every_uav(self.fleet, "telemetry"),
                                 self._handler(wire.Telemetry, self.state.on_telemetry)),
            s.declare_subscriber(keys.every_uav(self.fleet, "progress"),
                                 self._handler(wire.Progress, self.state.on_progress)),
            ext.declare_advanced_subscriber(
                s, keys.every_uav(self.fleet, "path"), self._handler(wire.Path, self.state.on_path),
                history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1)),
            ext.declare_advanced_subscriber(
                s, keys.intent_all(self.fleet), self._handler(wire.Intent, self.state.on_intent),
                history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1)),
            ext.declare_advanced_subscriber(
                s, keys.coordinator_allocation(self.fleet),
                self._handler(wire.CoordinatorStatus, self.state.on_allocation),
                history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1)),
        ]
        self._map.start()
        self._area_thread.start()
        return self

    def _wait_area(self) -> None:
        while not self._stop.is_set():
            try:
                self.state.set_area(self.client.status().area)
                return
            except (MapServiceUnreachable, MapServiceError, ValidationError) as error:
                log.info("waiting for the map service: %s", error)
                self._stop.wait(0.5)

    def close(self) -> None:
        self._stop.set()
        self._map.close()
        for declared in self._declared:
            declared.undeclare()
        self._declared = []

    def import_file(self, message: dict[str, Any]) -> dict[str, Any]:
        """A GeoJSON / ED-269 file dropped on the page: all its zones in one atomic edit."""
        page_id = str(message.get("request_id") or "")
        name, text = str(message.get("name") or "file"), message.get("text")
        if not isinstance(text, str):
            return error_reply(page_id, "malformed", f"{name}: no file text")
        try:
            result = read_zone_file(text)
        except ZoneFormatError as error:
            return error_reply(page_id, "malformed", f"{name}: {error}")
        if not result.zones:
            return error_reply(page_id, "malformed", f"{name}: no zones in the file")
        ops = [{"op": "add", "zone": z.model_dump(mode="json")} for z in result.zones]
        reply = self.edit({"request_id": page_id, "ops": ops})
        reply["imported"] = {"format": result.format, "zones": len(ops),
                             "warnings": result.warnings}
        return reply

    def submit_mission(self, message: dict[str, Any]) -> dict[str, Any]:
        """A fleet mission file from the page (``{"type": "mission", "request_id", "name",
        "text"}``), read and submitted to the coordinator exactly as ``fleet mission submit``
        does (the file's stem is the default mission id); the reply for the page (never
        raises). A file that is not a valid mission is refused here and nothing is sent."""
        from fleet.operator.commands.mission_cmd import (  # lazily: it imports the CLI's exit codes
            CoordinatorUnreachable,
            MissionFileError,
            load_fleet_mission,
            submit,
        )

        page_id = str(message.get("request_id") or "")
        name = _file_name(message.get("name"), "mission.json")
        text = message.get("text")
        if not isinstance(text, str):
            return error_reply(page_id, "malformed", f"{name}: no file text")
        with tempfile.TemporaryDirectory(prefix="fleet-console-") as tmp:
            path = Path(tmp) / name
            try:
                path.write_text(text, encoding="utf-8")
                mission = load_fleet_mission(path, self.fleet)
            except MissionFileError as error:
                return error_reply(page_id, "malformed", str(error).replace(str(path), name))
            except (OSError, UnicodeError) as error:
                return error_reply(page_id, "malformed", f"{name}: {error}")
        try:
            reply = submit(self.session, mission)
        except CoordinatorUnreachable as error:
            return error_reply(page_id, "unreachable", str(error))
        except ValidationError as error:
            return error_reply(page_id, "internal", f"the coordinator's reply: {error}")
        return {"type": "reply", "request_id": page_id, "accepted": reply.accepted,
                "revision": reply.revision,
                "rejection": None if reply.accepted else {"code": "rejected",
                                                          "message": reply.message},
                "mission": {"mission_id": reply.mission_id, "message": reply.message}}

    def edit(self, message: dict[str, Any]) -> dict[str, Any]:
        """Forward one edit from the page; the reply for the page (never raises)."""
        page_id = str(message.get("request_id") or "")
        try:
            request = edit_request(message, self.operator)
        except EditRefused as error:
            return error_reply(page_id, "malformed", str(error))
        try:
            reply = self.client.edit(request.ops, request_id=request.request_id)
        except MapServiceUnreachable as error:
            return error_reply(page_id, "unreachable", str(error))
        except (MapServiceError, ValidationError) as error:
            return error_reply(page_id, "internal", str(error))
        return reply_json(reply, page_id)


def _file_name(name: object, default: str) -> str:
    """A page's file name, safe as a name in a temporary directory (its stem is kept when it
    is a valid id, so the mission id defaults to it as with ``fleet mission submit``)."""
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", Path(str(name or "")).name)[:100].lstrip(".")
    return safe or default


class LiveSource:
    """The console server's source for a live fleet (see ``fleet.console.server.Source``)."""

    def __init__(self, feed: LiveFeed, tiles: str | None) -> None:
        self.feed = feed
        self.tiles = tiles

    def hello(self) -> dict[str, Any]:
        return {"type": "hello", "mode": "live", "fleet": self.feed.fleet,
                "operator": self.feed.operator, "tiles": self.tiles, "replay": None}

    def full(self) -> dict[str, Any]:
        return self.feed.state.full()

    def take_update(self) -> dict[str, Any] | None:
        return self.feed.state.take_update()

    def handle(self, message: dict[str, Any]) -> dict[str, Any] | None:
        if message.get("type") == "edit":
            return self.feed.edit(message)
        if message.get("type") == "import":
            return self.feed.import_file(message)
        if message.get("type") == "mission":
            return self.feed.submit_mission(message)
        return {"type": "error", "message": f"unknown message type {message.get('type')!r}"}
