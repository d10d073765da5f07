"""The shared flag parsers: good values parse, bad ones are clear ArgumentTypeErrors."""

from __future__ import annotations

import argparse

import pytest

from fleet.cli import argtypes


@pytest.mark.parametrize(("parse", "text", "want"), [
    (argtypes.lon_lat, "11.5,48.1", (11.5, 48.1)),
    (argtypes.positive, "2.5", 2.5),
    (argtypes.non_negative, "0", 0.0),
    (argtypes.fraction, "1", 1.0),
    (argtypes.sysid, "254", 254),
])
def test_good_values(parse, text, want) -> None:  # type: ignore[no-untyped-def]
    assert parse(text) == want


@pytest.mark.parametrize(("parse", "text", "words"), [
    (argtypes.lon_lat, "11.5", "LON,LAT"),
    (argtypes.lon_lat, "200,48", "not a valid"),
    (argtypes.lon_lat, "11,90", "not a valid"),
    (argtypes.positive, "0", "positive"),
    (argtypes.positive, "nan", "finite"),
    (argtypes.non_negative, "-1", ">= 0"),
    (argtypes.fraction, "1.5", "fraction"),
    (argtypes.sysid, "0", "1..254"),
    (argtypes.sysid, "x", "integer"),
])
def test_bad_values(parse, text, words) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(argparse.ArgumentTypeError, match=words):
        parse(text)
