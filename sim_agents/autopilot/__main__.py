"""``python -m sim_agents.autopilot --uav ID --connect udpout://127.0.0.1:PORT [flags]``.

One emulated autopilot (one vehicle) speaking MAVLink through MAVSDK's server plugins. Prints
one JSON line ``{"event": "ready", ...}`` on stdout once its plugins are up; stops on SIGINT or
SIGTERM; ``SIGUSR1`` drops the link for ``--link-outage-s`` seconds. Exit codes
(``fleet.contract.errors.ExitCode``): 0 stopped, 2 bad usage, 4 the connection could not be opened.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Sequence

from fleet.cli.argtypes import lon_lat, positive, sysid
from fleet.cli.service import Service, add_service_arguments, run_service
from fleet.contract.errors import ExitCode, UsageError
from fleet.contract.keys import check_chunk
from sim_agents.autopilot.model import BRAKE_M_S2, FAULTS, QUIRKS
from sim_agents.autopilot.relay import udpout_address


def quirks(text: str) -> frozenset[str]:
    names = frozenset(n.strip() for n in text.split(",") if n.strip() and n.strip() != "none")
    unknown = names - QUIRKS - FAULTS
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown PX4 behaviour(s) {sorted(unknown)}; "
                                         f"known: {', '.join(sorted(QUIRKS | FAULTS))}")
    return names


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sim_agents.autopilot",
        description="An emulated PX4-like multicopter autopilot (MAVSDK server plugins): "
        "arm, takeoff, missions with set-current, hold (reposition), land, geofence upload, "
        "position moving kinematically along the mission.",
    )
    p.add_argument("--uav", required=True, help="the UAV id (for logs)")
    p.add_argument("--connect", required=True, metavar="URL",
                   help="MAVSDK connection URL, e.g. udpout://127.0.0.1:14540 (the agent's "
                   "udpin port)")
    p.add_argument("--sysid", type=sysid, default=1, help="MAVLink system id (default 1)")
    p.add_argument("--home", type=lon_lat, default=(8.545594, 47.397742), metavar="LON,LAT",
                   help="where it stands at start (default: PX4 SITL's home, Zurich)")
    p.add_argument("--home-amsl-m", type=float, default=488.0,
                   help="home altitude above mean sea level (default 488)")
    p.add_argument("--time-scale", type=positive, default=1.0,
                   help="simulated seconds per wall second (default 1)")
    p.add_argument("--speed-m-s", type=positive, default=10.0,
                   help="cruise speed until a mission item changes it (default 10)")
    p.add_argument("--climb-rate-m-s", type=positive, default=3.0,
                   help="vertical speed (default 3)")
    p.add_argument("--brake-m-s2", type=positive, default=BRAKE_M_S2,
                   help="horizontal braking of a hold commanded while moving, served as PX4's "
                   f"MPC_ACC_HOR parameter (default {BRAKE_M_S2:g})")
    p.add_argument("--link-outage-s", type=positive, default=5.0,
                   help="how long SIGUSR1 drops the link, wall seconds (default 5)")
    p.add_argument("--px4-quirks", type=quirks, default=",".join(sorted(QUIRKS)),
                   metavar="LIST",
                   help="the PX4 behaviours to emulate, comma-separated (default all: "
                   + ", ".join(sorted(QUIRKS)) + "; 'none' for none), plus faults injected "
                   "once, off unless named: " + ", ".join(sorted(FAULTS)))
    add_service_arguments(p, "WARNING", bus=False)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("sim_agents.autopilot", build_parser().parse_args(argv), serve)


def serve(svc: Service) -> int | None:
    args = svc.args
    check_chunk(args.uav)
    if "fence_busy_once" in args.px4_quirks:
        try:
            udpout_address(args.connect)
        except ValueError as error:
            raise UsageError(f"fence_busy_once needs a udpout:// connection: {error}") from None
    from sim_agents.autopilot.node import Autopilot, Options  # loads the native library

    options = Options(uav_id=args.uav, connect=args.connect, sysid=args.sysid, home=args.home,
                      home_amsl_m=args.home_amsl_m, time_scale=args.time_scale,
                      speed_m_s=args.speed_m_s, climb_rate_m_s=args.climb_rate_m_s,
                      link_outage_s=args.link_outage_s, quirks=args.px4_quirks,
                      brake_m_s2=args.brake_m_s2)

    async def run(stop: asyncio.Event) -> int:
        def ready() -> None:
            svc.ready(uav=args.uav, sysid=args.sysid, connect=args.connect)

        try:
            await Autopilot(options).run(stop, ready)
        except Exception as error:
            if "onnection" in type(error).__name__:
                print(f"sim_agents.autopilot: cannot open {args.connect}: {error}",
                      file=sys.stderr)
                return ExitCode.LINK_UNAVAILABLE
            raise
        return ExitCode.OK

    return svc.run_async(run)


if __name__ == "__main__":
    sys.exit(main())
