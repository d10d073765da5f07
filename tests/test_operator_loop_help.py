"""``--help`` is plain text: no reST markup from the module docstrings it is made of."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys

from fleet.cli.main import build_parser, help_text
from tests.conftest import REPO

#: reST that must not reach a terminal: ``literals``, **bold**, :role:`targets`, "::" markers.
MARKUP = re.compile(r"``|\*\*|:[a-z]+:`|::\s*$", re.MULTILINE)
#: `fleet console` and `fleet replay` (fleet/console/commands.py) are another change's.
NOT_CHECKED = {"fleet console", "fleet replay"}


def _helps(parser: argparse.ArgumentParser, path: str) -> dict[str, str]:
    out = {path: parser.format_help()}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out |= _helps(sub, f"{path} {name}")
    return out


def test_no_help_shows_rest_markup() -> None:
    helps = _helps(build_parser(), "fleet")
    assert {"fleet zones", "fleet export", "fleet schema", "fleet security", "fleet mission",
            "fleet status", "fleet up", "fleet zones add"} <= set(helps)
    marked = {path: sorted(set(MARKUP.findall(text))) for path, text in helps.items()
              if path not in NOT_CHECKED and MARKUP.search(text)}
    assert marked == {}
    # What the docstrings said is still there, without the markup.
    assert "fleet export --uav U FILE: a live UAV's current path" in helps["fleet export"]
    assert "(fleet.operator.formats.export_files)" in helps["fleet export"]
    assert "    fleet export --uav uav1 uav1.plan" in helps["fleet export"]  # layout kept
    # The checker's twin: a docstring's raw markup is found.
    raw = argparse.ArgumentParser(description="Use ``fleet up`` (:mod:`fleet.x`)::\n\n    x",
                                  formatter_class=argparse.RawDescriptionHelpFormatter)
    assert MARKUP.search(raw.format_help())


def test_help_text_strips_each_kind_of_markup() -> None:
    doc = ("``fleet x``: **the** summary (:class:`~fleet.contract.errors.FleetError`, "
           ":mod:`fleet.cli`)::\n\n    fleet x --y\n\n::\n\n    fleet x --z\n\nEnd.\n")
    assert help_text(doc) == ("fleet x: the summary (FleetError, fleet.cli):\n\n"
                              "    fleet x --y\n\n    fleet x --z\n\nEnd.")
    assert help_text(None) == ""


def test_the_terminal_sees_the_same_plain_help() -> None:
    done = subprocess.run([sys.executable, "-m", "fleet.cli.main", "schema", "--help"],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "JSON Schema" in done.stdout
    assert not MARKUP.search(done.stdout), done.stdout
