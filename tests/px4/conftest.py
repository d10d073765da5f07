"""Fixtures of the PX4 SITL tests: skip with a one-line reason when no build is there."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.px4.sitl import Px4Sitl, sitl_dir, skip_reason

_slots = itertools.count(1)


@pytest.fixture
def px4(tmp_path: Path) -> Iterator[Px4Sitl]:
    why = skip_reason()
    if why is not None:
        pytest.skip(why)
    build = sitl_dir()
    assert build is not None
    with Px4Sitl(build, tmp_path, next(_slots)) as sitl:
        yield sitl
