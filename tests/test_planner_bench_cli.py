"""The benchmark commands shown in docs/benchmarks.md run (their numbers are not asserted:
speed is measured in benchmarks/, never timed in tests)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def run(*args: str) -> str:
    out = subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True,
                         text=True, timeout=600, check=True)
    return out.stdout


def test_bench_planner_quick_plan_only_runs(tmp_path: Path) -> None:
    out = run("benchmarks.bench_planner", "--quick", "--families", "small", "--plan-only",
              "--no-gaps", "--out", str(tmp_path / "p.json"))
    assert "| small (1 seeds) |" in out
    rows = json.loads((tmp_path / "p.json").read_text())["results"]["small"]
    # exact costs both ways, and Held-Karp (5 targets) is optimal on them: the same tour length
    assert rows[0]["length_best"] == pytest.approx(rows[0]["length_baseline"], rel=1e-9)


def test_bench_planner_seeds_picks_the_seeds(tmp_path: Path) -> None:
    out = run("benchmarks.bench_planner", "--families", "small", "--seeds", "2", "--plan-only",
              "--no-gaps", "--no-baseline", "--out", str(tmp_path / "p.json"))
    assert "| small (1 seeds) |" in out and out.startswith("small 2 ")


def test_bench_planner_repeat_times_each_call_several_times(tmp_path: Path) -> None:
    out = run("benchmarks.bench_planner", "--families", "small", "--seeds", "1", "--repeat",
              "3", "--no-gaps", "--out", str(tmp_path / "p.json"))
    assert "| small (1 seeds) |" in out
    row = json.loads((tmp_path / "p.json").read_text())["results"]["small"][0]
    assert row["repair_cpu_ms"] > 0 and row["replan_full_cpu_ms"] > 0
    bad = subprocess.run([sys.executable, "-m", "benchmarks.bench_planner", "--repeat", "0"],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "--repeat: must be at least 1" in bad.stderr


def test_bench_planner_memory_runs() -> None:
    got = json.loads(run("benchmarks.bench_planner", "--memory", "small"))
    assert got["family"] == "small" and got["rss_peak_mb"] >= got["rss_before_mb"] > 0


def test_bench_planner_phases_runs() -> None:
    """``--phases``: one line per plan, every phase's CPU time within the plan's (phases are
    nested in ``plan``), the graph's phases present (the maze builds a graph; the small
    family takes the tiny-field path since s9-q, without the graph's exact tests)."""
    rows = [json.loads(x) for x in run("benchmarks.bench_planner", "--phases", "maze",
                                       "--repeat", "2").splitlines()]
    assert len(rows) == 2
    for row in rows:
        assert row["family"] == "maze" and row["seed"] == 1 and row["plan"] > 0
        assert {"field", "exact tests of the graph", "StopPaths"} <= set(row)
        assert all(0 <= v <= row["plan"] for k, v in row.items()
                   if k not in ("family", "seed", "load"))


def test_bench_planner_repair_phases_runs() -> None:
    """``--repair-phases``: one line per repair, every phase within the repair's CPU time (as
    documented: ``--repair-phases small --repeat 5``)."""
    rows = [json.loads(x) for x in run("benchmarks.bench_planner", "--repair-phases", "small",
                                       "--repeat", "5").splitlines()]
    assert len(rows) == 5
    for row in rows:
        assert row["family"] == "small" and row["seed"] == 1 and row["repair"] > 0
        assert {"field update", "rings", "old legs' test", "blocking (every call)"} <= set(row)
        assert all(0 <= v <= row["repair"] for k, v in row.items()
                   if k not in ("family", "seed", "load"))


def test_bench_allocation_costs_only_runs() -> None:
    lines = [json.loads(x) for x in run("benchmarks.bench_allocation", "--costs-only",
                                        "--quick").splitlines()]
    assert [(r["uavs"], r["targets"]) for r in lines] == [(5, 50), (5, 200), (20, 50),
                                                          (20, 200)]


def test_bench_planner_tiny_sweep_runs() -> None:
    out = run("benchmarks.bench_planner", "--tiny-sweep", "--repeat", "5")  # as documented
    assert "| zones | targets |" in out and "| 5 | 5 |" in out and "| 30 | 10 |" in out
