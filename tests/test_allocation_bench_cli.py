"""The allocation and bad-input benchmark commands shown in docs/benchmarks.md run (their
numbers are not asserted: speed is measured in benchmarks/, never timed in tests)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run(*args: str) -> list[dict[str, object]]:
    out = subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True,
                         text=True, timeout=600, check=True)
    return [json.loads(x) for x in out.stdout.splitlines()]


def test_bench_allocation_costs_only_with_the_baseline_runs() -> None:
    """``--costs-only --repeat N --baseline`` (one case: ``--cases``): the matrix equals the
    plain baseline's entry for entry, every repeat timed, the load beside it."""
    rows = run("benchmarks.bench_allocation", "--costs-only", "--repeat", "2", "--baseline",
               "--cases", "5x50")
    assert [(r["uavs"], r["targets"]) for r in rows] == [(5, 50)]
    row = rows[0]
    assert row["inf_same"] is True and float(row["max_diff_m"]) <= 1e-6  # type: ignore[arg-type]
    assert len(row["costs_s_all"]) == 2  # type: ignore[arg-type]
    assert {"baseline_s", "baseline_cpu_s", "load_before", "load_after"} <= set(row)


def test_bench_bad_input_runs_and_refuses_with_reasons() -> None:
    rows = run("benchmarks.bench_bad_input", "--only",
               "plan_20000_zones,polygon_50000_vertices", "--timeout-s", "300")
    assert [r["case"] for r in rows] == ["plan_20000_zones", "polygon_50000_vertices"]
    assert [r["outcome"] for r in rows] == ["refused", "refused"]
    assert "20000 zones" in str(rows[0]["reason"]) and "50000 vertices" in str(rows[1]["reason"])
    assert all(float(r["peak_mb"]) > 0 for r in rows)  # type: ignore[arg-type]
