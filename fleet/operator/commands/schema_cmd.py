"""``fleet schema [MESSAGE]``: the JSON Schema of every message on the fleet bus.

::

    fleet schema                      # every message kind, one per line
    fleet schema path                 # the JSON Schema of one message kind
    fleet schema --out-dir docs/schemas   # write <kind>.schema.json for every kind

The schemas are generated from the contract models (:mod:`fleet.contract.messages`, pydantic's
``model_json_schema``), so they cannot disagree with what the processes accept; the copies in
``docs/schemas/`` are kept current by a test. Each has ``$id``
``urn:uav-fleet-planner:<kind>:v<schema_version>``, so another tool on the bus (a recorder, a
bridge) can decode and check what it receives.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from fleet.cli.main import EXIT_FAILED, EXIT_OK, EXIT_USAGE, help_text
from fleet.contract import messages as wire


def kinds() -> dict[str, type[wire.WireModel]]:
    """Every message kind (its ``kind`` field's value) → its model."""
    return {model.model_fields["kind"].default: model for model in wire.MESSAGE_TYPES}


def schema_of(kind: str) -> dict[str, Any]:
    model = kinds()[kind]
    schema: dict[str, Any] = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": f"urn:uav-fleet-planner:{kind}:v{wire.SCHEMA_VERSION}",
        **model.model_json_schema(mode="validation"),
    }
    return schema


def schema_text(kind: str) -> str:
    return json.dumps(schema_of(kind), indent=2, sort_keys=True) + "\n"


def schema_file_name(kind: str) -> str:
    return f"{kind}.schema.json"


def cmd_schema(args: argparse.Namespace) -> int:
    known = kinds()
    if args.message is not None and args.message not in known:
        print(f"fleet schema: unknown message {args.message!r} (one of "
              f"{', '.join(sorted(known))})", file=sys.stderr)
        return EXIT_USAGE
    if args.out_dir is not None:
        out = Path(args.out_dir)
        try:
            out.mkdir(parents=True, exist_ok=True)
            for kind in [args.message] if args.message else sorted(known):
                (out / schema_file_name(kind)).write_text(schema_text(kind), encoding="utf-8")
        except OSError as error:
            print(f"fleet schema: cannot write to {out}: {error.strerror or error}",
                  file=sys.stderr)
            return EXIT_FAILED
        return EXIT_OK
    if args.message is None:
        for kind in sorted(known):
            print(kind)
        return EXIT_OK
    sys.stdout.write(schema_text(args.message))
    return EXIT_OK


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "schema", help="print the JSON Schema of the bus messages",
        description=help_text(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("message", nargs="?", default=None,
                   help="a message kind (e.g. path, map_change); none: list the kinds")
    p.add_argument("--out-dir", default=None, metavar="DIR",
                   help="write <kind>.schema.json files into DIR instead of printing")
    p.set_defaults(func=cmd_schema)


if __name__ == "__main__":
    from fleet.operator.commands.command import run_single

    sys.exit(run_single(register))
