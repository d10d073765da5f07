"""``python -m agents.planner --uav ID [bus flags]``: run one UAV's planner agent.

Prints one JSON line ``{"event": "ready", ...}`` on stdout once it serves; stops on SIGINT or
SIGTERM. Exit codes: 0 stopped, 2 bad usage, 3 the bus could not be opened.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from pydantic import ValidationError

from agents.planner.node import PlannerNode
from fleet.cli.service import Service, add_service_arguments, run_service
from fleet.contract import messages as wire


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m agents.planner",
        description="One UAV's planner agent: plans its mission around the fleet's active "
        "zones and repairs only the affected legs when they change.",
    )
    parser.add_argument("--uav", required=True, help="the UAV id (keys uav/<ID>/...)")
    parser.add_argument("--full-replan", action="store_true",
                        help="re-plan the whole mission on every change (benchmark baseline)")
    parser.add_argument("--ground-amsl-m", type=float, default=0.0,
                        help="ground elevation for zones with AMSL limits (default 0)")
    parser.add_argument("--settle-s", type=float, default=1.0,
                        help="after start, wait this long for the UAV's telemetry before the "
                        "first plan, so a UAV already flying is planned from where it is")
    parser.add_argument("--separation", type=_minima, default=wire.SeparationMinima(),
                        metavar="H,V,T",
                        help="separation minima from other UAVs of the fleet: horizontal m, "
                        "vertical m, time buffer s (default 30,15,5); the planner publishes its "
                        "UAV's 4-D intent and deconflicts against higher-priority intents")
    parser.add_argument("--no-separation", action="store_true",
                        help="publish no intent and ignore other UAVs (benchmark baseline)")
    parser.add_argument("--time-scale", type=float, default=1.0,
                        help="simulated seconds per wall second of the vehicles (default 1): "
                        "intents are in wall time")
    add_service_arguments(parser, "WARNING")
    return parser


def _minima(text: str) -> wire.SeparationMinima:
    try:
        h, v, t = (float(x) for x in text.split(","))
        return wire.SeparationMinima(horizontal_m=h, vertical_m=v, time_s=t)
    except (ValueError, ValidationError) as error:
        raise argparse.ArgumentTypeError(
            f"expected H,V,T (three numbers >= 0, e.g. 30,15,5), got {text!r}") from error


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("agents.planner", build_parser().parse_args(argv), serve)


def serve(svc: Service) -> None:
    args = svc.args
    fleet = svc.fleet
    node = PlannerNode(svc.open_bus(), fleet, args.uav, full_replan=args.full_replan,
                       ground_amsl_m=args.ground_amsl_m, settle_s=args.settle_s,
                       separation=None if args.no_separation else args.separation,
                       time_scale=args.time_scale)
    node.serve(svc.stop, lambda: svc.ready(fleet=fleet, uav=args.uav))


if __name__ == "__main__":
    sys.exit(main())
