"""``fleet up``'s launcher: router, map service, N planner agents and N vehicles, supervised.

:class:`FleetRun` starts every part as its own process (see ``supervisor``), feeds the map
service the scenario's zones, starts the coordinator and submits the scenario as a fleet
mission to it (the coordinator shares the targets and publishes each UAV's mission; with
``coordinator=False`` the launcher publishes missions split by the simple rule of
``fleet_scenario`` itself), plays the timed zone events, records what the fleet publishes
(telemetry, progress, paths: ``recorder``) into the run directory, and stops everything at
the end; the summary (``summary``) is computed after the run. The
launcher process itself is a bus client like any other: it holds the mission publishers, so a
restarted planner agent gets its mission back from their cache.

Run directory layout: ``logs/<process>.log``, ``map.db`` (a fresh zone journal per run),
``vehicles/<uav>.state`` (sim vehicles' restart state), ``telemetry.jsonl``, ``paths.jsonl``,
``progress.jsonl``, ``events.jsonl`` (zone edits with their revisions), ``missions.jsonl``
and ``allocation.jsonl`` (every mission and allocation the coordinator published),
``summary.json``, and while the fleet runs ``endpoint`` and ``fleet`` (where clients find it,
see ``fleet.contract.endpoint``). Children named in ``no_restart`` are not restarted when they
die (a *lost* UAV, for tests and drills).
"""

from __future__ import annotations

import json
import logging
import math
import socket
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import zenoh
from zenoh import ext

from fleet.cli.main import COMMAND_MODULES
from fleet.contract import endpoint as run_files
from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import declare_topic_publisher, open_session
from fleet.operator.commands.mission_cmd import CoordinatorUnreachable
from fleet.operator.commands.mission_cmd import status as coordinator_status
from fleet.operator.commands.mission_cmd import submit as submit_mission
from fleet.operator.launch.recorder import Recorder, UavView, ZoneEventRecord
from fleet.operator.launch.summary import RunSummary
from fleet.operator.launch.supervisor import Supervisor
from fleet.operator.scenarios.fleet_scenario import (
    FleetScenario,
    UavSpec,
    pad_spacing_m,
    split_targets,
    wire_zone,
)
from fleet.security.launch import OPERATOR, FleetBus, fleet_bus
from fleet.services.map_client import MapClient, MapServiceError, MapServiceUnreachable

#: A scenario's zone events are timed from the moment every UAV has its first path (a zone
#: event played before the UAVs have paths tests nothing: no path to repair); a UAV that
#: never gets one does not hold the events back longer than this (wall seconds).
FIRST_PATHS_WAIT_S = 60.0
#: The per-UAV agents are forked from a template that imported these once (``supervisor``):
#: what ``python -m MODULE`` imports at start, and the planner's first plan (scipy's kernels,
#: which a sim vehicle never loads: two templates, so neither role carries the other's pages).
#: The services (router, map service, coordinator: ``fleet SUBCOMMAND``, which imports only
#: that subcommand's module) come from a third one, which imports those three modules only.
SERVICES = ("router", "map-service", "coordinator")
FORKED = {
    "agents.planner": ("agents.planner.__main__", "fleet.contract.endpoint",
                       "planner_core.planner", "planner_core.repair", "planner_core.graph",
                       "planner_core.router"),
    # the entry imports the agent lazily (``--help`` stays light): the template imports what
    # ``serve`` does, else every forked vehicle imported 275 modules (pydantic, numpy, shapely,
    # the wire models, the agent) after the fork: +34 MB private and ~0.5 s of CPU each
    "sim_agents.vehicle": ("sim_agents.vehicle.__main__", "asyncio", "typing_extensions",
                           "fleet.contract.messages", "fleet.contract.endpoint",
                           "fleet.vehicle.agent", "fleet.vehicle.fault_injection",
                           "fleet.vehicle.rules", "sim_agents.vehicle.driver"),
    "fleet.cli.main": ("fleet.cli.main", *(COMMAND_MODULES[c] for c in SERVICES)),
}
#: The agents start in batches of this many UAVs (planner and vehicle each), the next batch once
#: the last one's vehicles are heard (their sessions are open) or after START_BATCH_WAIT_S:
#: forked agents connect at once, and 200 TLS handshakes in the same instant were more than the
#: router answered within a session's open timeout (100 UAVs on the loaded 2 cores: most agents
#: exited 3 and were restarted again and again); 40 at once (20 UAVs) connected.
START_BATCH_UAVS = 20
START_BATCH_WAIT_S = 5.0
#: The per-UAV agent modules, started ``agent_nice`` steps nicer than the services (router, map
#: service, coordinator), which every agent waits on: on the saturated 2 cores an edit's burst
#: of 2 N agents otherwise competes with the router that carries it (see docs/benchmarks.md).
AGENT_MODULES = ("agents.planner", "sim_agents.vehicle", "agents.mavsdk_vehicle")
#: ``fleet up``'s default niceness increment of the agents: 0, the same priority as the services
#: (nice 10 showed no gain beyond the runs' spread at 50 and 100 UAVs: docs/benchmarks.md, g9s2)
AGENT_NICE = 0
log = logging.getLogger("fleet.up")
#: ``--vehicle mavsdk``: UAV i's agent listens for its PX4 on UDP MAVSDK_BASE_PORT + i.
MAVSDK_BASE_PORT = 14540


class Stopped(Exception):
    """The run was asked to stop (a signal) while it was still starting."""


class EndpointInUse(RuntimeError):
    """The endpoint ``fleet up`` should listen on is taken."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


class FleetRun(RunSummary):
    """One run of a fleet; call :meth:`run` once."""

    def __init__(self, scenario: FleetScenario, run_dir: Path, *, n_uavs: int | None = None,
                 time_scale: float = 1.0, fleet: str = "demo", vehicle: str = "sim",
                 vehicle_args: tuple[str, ...] = (), planner_args: tuple[str, ...] = (),
                 coordinator: bool = True, no_restart: tuple[str, ...] = (),
                 coordinator_args: tuple[str, ...] = (), listen: str | None = None,
                 secure: bool = True, fork_agents: bool = True,
                 agent_nice: int = AGENT_NICE, router_tx_threads: int | None = None) -> None:
        self.sc = scenario
        self.listen = listen  # None: a free loopback port
        self.run_dir = run_dir
        self.time_scale = time_scale
        self.fleet = keys.check_chunk(fleet)
        self.vehicle = vehicle
        self.vehicle_args = vehicle_args
        self.planner_args = planner_args
        self.coordinator = coordinator
        self.no_restart = frozenset(no_restart)
        self.coordinator_args = coordinator_args
        self.secure = secure  # mutual TLS + the fleet ACL (fleet.security.launch)
        self.bus: FleetBus | None = None
        self.frame = scenario.frame
        self.uavs = _uav_list(scenario, n_uavs)
        self.assignment = split_targets(_with_uavs(scenario, self.uavs))
        self.recorder = Recorder(self.frame, {
            u.id: UavView(u.id, [] if coordinator else [t.id for t in self.assignment[u.id]])
            for u in self.uavs})
        self.events = [ZoneEventRecord(e.at_s, "add" if e.add else "remove",
                                       e.add.id if e.add else str(e.remove))
                       for e in scenario.events]
        # fork_agents=False: every agent a fresh interpreter (the start-up benchmark's baseline)
        forked = {m: pre for m, pre in FORKED.items()
                  if fork_agents and (vehicle == "sim" or m != "sim_agents.vehicle")}
        self.agent_nice = agent_nice  # the agents' niceness increment (AGENT_MODULES)
        self.router_tx_threads = router_tx_threads  # `fleet router --tx-threads` (None: Zenoh's)
        self.sup = Supervisor(run_dir, forked=forked,
                              nice={m: agent_nice for m in AGENT_MODULES})
        self.t0 = math.nan
        self.t_agents = math.inf  # monotonic time the agents were started
        self.stopped_by = ""  # the signal that stopped the run, if any
        self._stop = threading.Event()
        #: time.time() - time.monotonic(), to put the journal's commit times on the tracks' clock
        self.wall_minus_mono = time.time() - time.monotonic()
        self.endpoint = ""
        self.session: zenoh.Session | None = None
        #: start-up milestones, monotonic: router, map_service, coordinator, mission, agents
        #: (every agent process started; the benchmarks' start-up breakdown)
        self.marks: dict[str, float] = {}

    @property
    def views(self) -> dict[str, UavView]:
        return self.recorder.views

    @property
    def paths(self) -> list[tuple[float, wire.Path]]:
        return self.recorder.paths

    # --- the run --------------------------------------------------------------------------
    def run(self, stop: threading.Event, timeout_s: float,
            on_tick: Callable[[FleetRun], None] | None = None) -> dict[str, Any]:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        for stale in ("map.db", "map.db-wal", "map.db-shm", "coordinator.db",
                      "coordinator.db-wal", "coordinator.db-shm"):
            (self.run_dir / stale).unlink(missing_ok=True)
        self.recorder.open(self.run_dir)
        started = time.monotonic()
        self._stop = stop
        try:
            host, port = listen_address(self.listen)
            self.sup.start_templates()  # they import while the credentials are made
            self.bus = fleet_bus(self.run_dir, self.fleet, [u.id for u in self.uavs],
                                 secure=self.secure, host=host, port=port)
            self._start_router()
            run_files.write_run_files(self.run_dir, self.endpoint, self.fleet,
                                      self.bus.configs.get(OPERATOR))
            with open_session(self.bus.settings("launcher")) as s:
                self._serve(s, stop, timeout_s, on_tick)
        except Stopped:
            log.warning("stopped while starting")
        finally:
            run_files.remove_run_files(self.run_dir)
            self.sup.stop_all()
            self.recorder.close()
        summary = self.summary(time.monotonic() - started)
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        return summary

    def _start_router(self) -> None:
        assert self.bus is not None
        host, port, self.endpoint = self.bus.host, self.bus.port, self.bus.endpoint
        router = self.sup.start("router", self.sup.python_module(
            "fleet.cli.main", "router", *self.bus.router_args(),
            *(() if self.router_tx_threads is None
              else ("--tx-threads", str(self.router_tx_threads)))), restart=False)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not self._stop.is_set():
            if router.proc is not None and router.proc.poll() is not None:
                raise EndpointInUse(f"the router could not listen on {self.endpoint} (see "
                                    f"{self.sup.log_dir / 'router.log'}); pick another "
                                    "endpoint with --listen")
            try:
                with socket.create_connection((host, port), timeout=0.2):
                    router.restart = True
                    self.marks["router"] = time.monotonic()
                    return
            except OSError:
                time.sleep(0.05)
        if self._stop.is_set():
            raise Stopped
        raise RuntimeError(f"the router did not open {self.endpoint}")

    def _bus(self, principal: str, *extra: str) -> list[str]:
        assert self.bus is not None
        return [*self.bus.args(principal), *extra]

    def operator_bus_args(self) -> list[str]:
        """Bus flags for an operator tool the launcher starts (the console): the run's
        operator credential on a secured bus."""
        return self._bus(OPERATOR)

    def _serve(self, session: zenoh.Session, stop: threading.Event, timeout_s: float,
               on_tick: Callable[[FleetRun], None] | None) -> None:
        self.session = session
        lon, lat = self.sc.origin
        # the coordinator starts with the map service (it waits for the map service's area
        # itself); the fleet mission is submitted once the zones are in, the agents start once
        # it is allocated (submitted after them, at 100 UAVs the allocation, competing with 200
        # starting agents and their telemetry, did not answer within the submit's 30 s)
        self.sup.start_many([("map-service", self.sup.python_module(
            "fleet.cli.main", "map-service", "--db", str(self.run_dir / "map.db"),
            "--origin", f"{lon},{lat}", "--area-radius-m", str(self.sc.area_radius_m),
            *self._bus("map-service")), True), *self._coordinator_spec()])
        client = MapClient(session, self.fleet, operator="launcher" if self.secure else "")
        self._wait(client.answers, 30, "the map service")
        self.marks["map_service"] = time.monotonic()
        if on_tick is not None:  # the first tick: the console starts while the agents do
            on_tick(self)
        if self.sc.zones:
            reply = client.batch([wire.AddOp(zone=wire_zone(z, self.frame)) for z in
                                  self.sc.zones])
            if not reply.accepted:
                raise RuntimeError(f"the scenario's zones were rejected: {reply.rejection}")
        subs: list[Any] = list(self.recorder.subscribe(session, self.fleet))
        publishers: list[ext.AdvancedPublisher] = []
        if self.coordinator:
            self._submit_to_coordinator(session)
        else:
            publishers = self._publish_missions(session)
        self.t_agents = time.monotonic()
        self._start_agents()
        self.t0 = self.marks["agents"] = time.monotonic()
        pending = list(zip(self.sc.events, self.events, strict=True))
        deadline = self.t0 + timeout_s
        events_t0 = math.inf  # the scenario's event clock: from every UAV's first path
        try:
            while not stop.is_set() and time.monotonic() < deadline:
                now = time.monotonic()
                if not math.isfinite(events_t0) and (
                        all(v.paths > 0 for v in self.views.values())
                        or now - self.t0 > FIRST_PATHS_WAIT_S):
                    events_t0 = now
                while pending and now >= events_t0 + pending[0][0].at_s / self.time_scale:
                    event, rec = pending.pop(0)
                    self._apply_event(client, event, rec)
                for name in self.sup.poll():
                    log.warning("restarted %s", name)
                if on_tick is not None:
                    on_tick(self)
                if all(v.complete or v.id in self.recorder.lost for v in self.views.values()) \
                        and not pending:
                    break
                stop.wait(0.1)
        finally:
            for d in (*subs, *publishers):
                d.undeclare()

    def _coordinator_spec(self) -> list[tuple[str, list[str], bool]]:
        """``fleet coordinator``'s child (none without a coordinator)."""
        if not self.coordinator:
            return []
        return [("coordinator", self.sup.python_module(
            "fleet.cli.main", "coordinator", *self._bus("coordinator"),
            # durable: a restarted coordinator resumes the same mission (no target twice)
            "--state-db", str(self.run_dir / "coordinator.db"), *self.coordinator_args), True)]

    def _submit_to_coordinator(self, session: zenoh.Session) -> None:
        """Submit the scenario to the (started) coordinator as a fleet mission."""

        def answers() -> bool:
            try:
                coordinator_status(session, self.fleet, timeout_s=1.0)
            except CoordinatorUnreachable:
                return False
            return True

        self._wait(answers, 30, "the coordinator")
        self.marks["coordinator"] = time.monotonic()
        to_ll = self.frame.to_wgs84
        mission = wire.FleetMission(
            fleet=self.fleet, mission_id=self.sc.name,
            uavs=[wire.FleetUav(id=u.id, start=to_ll(*u.start), final=to_ll(*u.final),
                                speed_m_s=self.sc.speed_m_s) for u in self.uavs],
            targets=[wire.FleetTarget(id=t.id, position=to_ll(*t.xy),
                                      task=wire.Task(type="hover", duration_s=t.hover_s))
                     for t in self.sc.targets],
            altitude_m=self.sc.altitude_m, margin_m=self.sc.margin_m,
            issued_at=datetime.now(UTC))
        reply = submit_mission(session, mission, timeout_s=30.0)
        if not reply.accepted:
            raise RuntimeError(f"the coordinator rejected the mission: {reply.message}")
        self.marks["mission"] = time.monotonic()

    def _publish_missions(self, session: zenoh.Session) -> list[ext.AdvancedPublisher]:
        pubs = []
        to_ll = self.frame.to_wgs84
        for u in self.uavs:
            pub = declare_topic_publisher(session, keys.MISSION, self.fleet, u.id)
            mission = wire.Mission(
                fleet=self.fleet, uav_id=u.id, mission_id=f"{self.sc.name}-{u.id}", revision=1,
                start=to_ll(*u.start), final=to_ll(*u.final),
                targets=[wire.MissionTarget(id=t.id, position=to_ll(*t.xy),
                                            task=wire.Task(type="hover", duration_s=t.hover_s))
                         for t in self.assignment[u.id]],
                altitude_m=self.sc.altitude_m, speed_m_s=self.sc.speed_m_s,
                margin_m=self.sc.margin_m, issued_at=datetime.now(UTC))
            pub.put(wire.to_json_bytes(mission))
            pubs.append(pub)
        return pubs

    def _start_agents(self) -> None:
        """Every UAV's agents, in batches (see START_BATCH_UAVS)."""
        previous: list[UavSpec] = []
        for i in range(0, len(self.uavs), START_BATCH_UAVS):
            deadline = time.monotonic() + START_BATCH_WAIT_S
            while previous and time.monotonic() < deadline and not all(
                    self.views[u.id].last_seen > 0 for u in previous):
                if self._stop.is_set():
                    raise Stopped
                time.sleep(0.05)
            previous = self.uavs[i:i + START_BATCH_UAVS]
            self.sup.start_many([spec for u in previous for spec in self._agent_specs(u)])

    def _agent_specs(self, u: UavSpec) -> list[tuple[str, list[str], bool]]:
        """UAV ``u``'s planner and vehicle children (``Supervisor.start_many``)."""
        lon, lat = self.frame.to_wgs84(*u.start)
        m = self.sc.separation
        specs = [(f"planner-{u.id}", self.sup.python_module(
            "agents.planner", "--uav", u.id, *self._bus(f"planner.{u.id}"), "--log-level", "INFO",
            "--time-scale", str(self.time_scale),
            "--separation", f"{m.horizontal_m},{m.vertical_m},{m.time_s}",
            *self.planner_args), f"planner-{u.id}" not in self.no_restart)]
        state_dir = self.run_dir / "vehicles"
        state_dir.mkdir(exist_ok=True)
        (state_dir / f"{u.id}.state").unlink(missing_ok=True)
        (state_dir / f"{u.id}.track.jsonl").unlink(missing_ok=True)
        if self.vehicle == "sim":
            specs.append((f"vehicle-{u.id}", self.sup.python_module(
                "sim_agents.vehicle", "--uav", u.id, "--start", f"{lon},{lat}",
                "--time-scale", str(self.time_scale), "--state-file",
                str(state_dir / f"{u.id}.state"), "--track-file",
                str(state_dir / f"{u.id}.track.jsonl"),
                *self._bus(f"vehicle.{u.id}"), "--log-level", "INFO",
                *self.vehicle_args), f"vehicle-{u.id}" not in self.no_restart))
        else:
            # One PX4 per UAV: instance i listens on UDP 14540 + i with system id i + 1 (PX4
            # SITL's convention; see docs/px4.md).
            i = self.uavs.index(u)
            specs.append((f"vehicle-{u.id}", self.sup.python_module(
                "agents.mavsdk_vehicle", "--uav", u.id, "--connect",
                f"udpin://127.0.0.1:{MAVSDK_BASE_PORT + i}", "--sysid", str(i + 1),
                "--track-file", str(state_dir / f"{u.id}.track.jsonl"),
                *self._bus(f"vehicle.{u.id}"), *self.vehicle_args),
                f"vehicle-{u.id}" not in self.no_restart))
        return specs

    def _apply_event(self, client: MapClient, event: Any, rec: ZoneEventRecord) -> None:
        try:
            reply = (client.add(wire_zone(event.add, self.frame)) if event.add is not None
                     else client.remove(event.remove))
        except (MapServiceUnreachable, MapServiceError) as exc:
            rec.error = str(exc)
            return
        rec.accepted_at = time.monotonic()
        rec.revision = reply.revision
        if not reply.accepted:
            rec.error = reply.rejection.message if reply.rejection else "rejected"
        self.recorder.write("events", {
            "t": rec.accepted_at, "at_s": rec.at_s, "what": rec.what, "zone": rec.zone_id,
            "revision": rec.revision, "error": rec.error})
        log.info("event %s %s at %.1f s: revision %d %s", rec.what, rec.zone_id, rec.at_s,
                 rec.revision, rec.error)

    def _wait(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._stop.is_set():
                raise Stopped
            if predicate():
                return
            time.sleep(0.05)
        raise RuntimeError(f"timed out waiting for {what}")



def listen_address(listen: str | None) -> tuple[str, int]:
    """``tcp/HOST:PORT`` -> (host, port), checked free now; None: a free loopback port."""
    if listen is None:
        return "127.0.0.1", free_port()
    proto, _, address = listen.partition("/")
    host, _, port_s = address.rpartition(":")
    if proto != "tcp" or not host or not port_s.isdigit() or not 0 <= int(port_s) <= 65535:
        raise ValueError(f"--listen {listen!r}: expected tcp/HOST:PORT, e.g. "
                         "tcp/127.0.0.1:7447")
    port = int(port_s) or free_port()
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is not "taken"
        try:
            sock.bind((host, port))
        except OSError as exc:
            raise EndpointInUse(
                f"cannot listen on tcp/{host}:{port}: {exc.strerror} (another fleet up or "
                f"Zenoh router?); pick another endpoint with --listen, e.g. "
                f"--listen tcp/{host}:{port + 1}") from None
    return host, port


def _uav_list(sc: FleetScenario, n: int | None) -> list[UavSpec]:
    """The scenario's UAVs, the first ``n`` of them, or more on a grid of pads beside the first
    one: rows of ten, ``pad_spacing_m`` apart (more than the horizontal separation minimum),
    the first row east of the first pad, the next rows south of it, skipping any cell closer
    than the spacing to a pad already taken."""
    uavs = list(sc.uavs)
    if n is None:
        return uavs
    if n <= len(uavs):
        return uavs[:n]
    spacing = pad_spacing_m(sc.separation)
    taken = [p for u in uavs for p in (u.start, u.final)]
    x0, y0 = uavs[0].start
    cell = 0
    for k in range(len(uavs), n):
        while True:
            row, col = divmod(cell, 10)
            cell += 1
            start = (x0 + spacing * col, y0 - spacing * row)
            if all(math.dist(start, p) >= spacing - 1e-9 for p in taken):
                break
        taken.append(start)
        uavs.append(UavSpec(f"uav{k + 1}", start, start))
    return uavs


def _with_uavs(sc: FleetScenario, uavs: list[UavSpec]) -> FleetScenario:
    from dataclasses import replace

    return replace(sc, uavs=tuple(uavs))
