"""``fleet security init DIR`` (credentials for a real deployment) and ``fleet security table``.

``init`` creates a fleet CA, one certificate (or user/password) per process, a ground router
config and, with ``--uav-routers``, one router per UAV that meshes with the ground router over
mutual TLS; every process gets its own ``<principal>.json5`` to pass with ``--zenoh-config``.
Rotation: run ``init`` again into a fresh directory (a new CA), deploy, restart — the routers
then refuse every credential of the old CA.

``table`` prints the role table (principal, capability, key expression) that the ACL is
generated from, as Markdown (docs/security.md shows it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from fleet.cli.main import EXIT_OK, EXIT_USAGE, help_text
from fleet.contract import endpoint, keys, link_profiles
from fleet.security import acl, credentials

GROUND = "router.ground"


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "security", help="credentials, router configs and the ACL of a secured fleet",
        description=help_text(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter)
    actions = parser.add_subparsers(dest="security_command", metavar="ACTION")
    init = actions.add_parser("init", help="create a CA, credentials and Zenoh configs in DIR")
    init.add_argument("directory", type=Path, metavar="DIR",
                      help="where to write the CA, the credentials and the router configs")
    _principal_flags(init)
    init.add_argument("--auth", choices=["tls", "usrpwd"], default="tls",
                      help="mutual TLS (default) or user/password over TCP (no encryption)")
    init.add_argument("--ground-listen", default=None, metavar="ENDPOINT",
                      help="the ground router's listener (default tls/0.0.0.0:7447, "
                      "tcp/0.0.0.0:7447 with --auth usrpwd)")
    init.add_argument("--ground-connect", default=None, metavar="ENDPOINT",
                      help="how the others reach the ground router (default "
                      "tls/localhost:7447; the host must be a name in its certificate)")
    init.add_argument("--uav-routers", action="store_true",
                      help="also a router per UAV (router.<uav>, listening on loopback for "
                      "that UAV's planner and vehicle, meshing with the ground router; the "
                      "ground and UAV routers get the radio-link transport settings, "
                      "fleet.contract.link_profiles)")
    init.add_argument("--uav-listen", default=None, metavar="ENDPOINT",
                      help="each UAV router's listener, also what that UAV's planner and "
                      "vehicle connect to (default tls/127.0.0.1:7447)")
    init.add_argument("--force", action="store_true", help="overwrite a non-empty DIR")
    init.set_defaults(func=cmd_init)
    table = actions.add_parser("table", help="print the role table as Markdown")
    _principal_flags(table)
    table.set_defaults(func=cmd_table)
    def usage(_args: argparse.Namespace) -> int:
        parser.print_help()
        return EXIT_USAGE

    parser.set_defaults(func=usage)


def _principal_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fleet", default=None,  # one default for every command
                        help=f"fleet name (default: ${endpoint.ENV_FLEET}, else the running "
                        f"fleet's RUN_DIR/fleet, else '{endpoint.DEFAULT_FLEET_NAME}')")
    parser.add_argument("--uav", action="append", default=[], metavar="ID",
                        help="a UAV (repeatable): credentials planner.ID and vehicle.ID")
    parser.add_argument("--operator", action="append", default=[], metavar="NAME",
                        help="an operator (repeatable): credential operator.NAME")


def _principals(args: argparse.Namespace) -> list[str]:
    uavs = [keys.check_chunk(u) for u in args.uav]
    return ["map-service", "coordinator", *[f"operator.{keys.check_chunk(o)}" for o in
                                            args.operator],
            *[f"planner.{u}" for u in uavs], *[f"vehicle.{u}" for u in uavs]]


def cmd_init(args: argparse.Namespace) -> int:
    try:
        principals = _principals(args)
        args.fleet = keys.check_chunk(endpoint.resolve_fleet(args.fleet))
    except keys.KeyNameError as error:
        print(f"fleet security init: {error}", file=sys.stderr)
        return EXIT_USAGE
    directory: Path = args.directory
    if directory.exists() and any(directory.iterdir()) and not args.force:
        print(f"fleet security init: {directory} is not empty (use --force)", file=sys.stderr)
        return EXIT_USAGE
    tls = args.auth == "tls"
    scheme = "tls" if tls else "tcp"
    ground_listen = args.ground_listen or f"{scheme}/0.0.0.0:7447"
    ground_connect = args.ground_connect or f"{scheme}/localhost:7447"
    uav_routers = [f"router.{u}" for u in args.uav] if args.uav_routers else []
    everyone = [GROUND, *uav_routers, *principals]
    host = ground_connect.split("/", 1)[-1].rsplit(":", 1)[0]
    material = credentials.create(directory, args.fleet, everyone, args.auth,
                                  hosts={GROUND: [host]})
    link: link_profiles.LinkType = "radio" if uav_routers else "lan"
    written = credentials.write_configs(material, everyone, router=GROUND,
                                        listen=[ground_listen], connect_to=[ground_connect],
                                        link=link)
    local = args.uav_listen or f"{scheme}/127.0.0.1:7447"
    for router in uav_routers:
        uav = router.split(".", 1)[1]
        written[router] = credentials.write_router(material, router, everyone, [local],
                                                   [ground_connect], link)
        for name in (f"planner.{uav}", f"vehicle.{uav}"):  # they talk to their UAV's router
            written[name] = credentials.write_client(material, name, [local])
    print(json.dumps({"directory": str(directory), "fleet": args.fleet, "auth": args.auth,
                      "configs": {name: str(path) for name, path in written.items()}}, indent=2))
    return EXIT_OK


def cmd_table(args: argparse.Namespace) -> int:
    try:
        principals = _principals(args)
        fleet = keys.check_chunk(endpoint.resolve_fleet(args.fleet))
    except keys.KeyNameError as error:
        print(f"fleet security table: {error}", file=sys.stderr)
        return EXIT_USAGE
    print("| principal | capability | key expression |")
    print("|---|---|---|")
    for principal, capability, key_expr in acl.table(fleet, principals):
        print(f"| `{principal}` | {capability} | `{key_expr}` |")
    return EXIT_OK


if __name__ == "__main__":
    from fleet.operator.commands.command import run_single

    sys.exit(run_single(register))
