"""bench_fleet's published telemetry rate, from a recording (issue 17: at 100 UAVs it came out
1,596 Hz per UAV: a starved recorder took one UAV's samples in a burst, milliseconds apart, and
the receipt times divided the sequence numbers)."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta

import pytest

from benchmarks.bench_fleet import published_rate

T0 = datetime(2026, 12, 18, 17, 0, tzinfo=UTC)


def _line(uav: str, seq: int, sent_s: float, received_s: float) -> str:
    sent = (T0 + timedelta(seconds=sent_s)).isoformat().replace("+00:00", "Z")
    return json.dumps({"t": received_s, "msg": {"kind": "telemetry", "uav_id": uav,
                                                "seq": seq, "time": sent}})


def _recording(hz: float, burst: bool) -> list[str]:
    """Two UAVs sending at ``hz`` for 20 s; ``burst``: the recorder took all of u1's samples
    at once at the end, 1 ms apart (it fell behind on u1's link and caught up)."""
    lines = []
    for uav in ("u0", "u1"):
        for k in range(int(20 * hz) + 1):
            sent = k / hz
            received = sent + 0.05
            if burst and uav == "u1":
                received = 20.1 + 0.001 * k
            lines.append(_line(uav, 100 + k, sent, received))
    lines.sort(key=lambda line: json.loads(line)["t"])  # the recording is in receipt order
    return lines


@pytest.mark.parametrize("hz", [5.0, 2.5])
def test_a_burst_of_late_samples_does_not_inflate_the_rate(hz: float) -> None:
    """The recorder fell behind for u1: the rate is still the vehicles' own (the sequence
    numbers over their send times), 5 Hz or, for vehicles falling behind, 2.5 Hz. With the
    receipt times u1 came out near 5,000 Hz."""
    rate = published_rate(_recording(hz, burst=True), (0.0, 30.0))
    assert rate == pytest.approx(hz)


@pytest.mark.parametrize("hz", [5.0, 2.5])
def test_an_orderly_recording_gives_the_sending_rate(hz: float) -> None:
    """The valid twin: samples received in their rhythm give the same rate."""
    assert published_rate(_recording(hz, burst=False), (0.0, 30.0)) == pytest.approx(hz)


def test_only_the_window_counts_and_an_empty_window_has_no_rate() -> None:
    lines = _recording(5.0, burst=False)
    assert published_rate(lines, (0.0, 10.06)) == pytest.approx(5.0)  # 10 s of it
    assert published_rate(lines, (100.0, 200.0)) is None
