"""``fleet plan`` / ``replan`` / ``demo``: the real command, its plan files and figures.

Every leg of every written plan is checked against the zones with exact shapely predicates
(never by sampling points): a segment may touch a zone's boundary but not enter its interior.
"""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import shapely
from shapely.geometry import LineString

from fleet.cli.main import main
from fleet.operator.commands.plan_cmd import run_plan, run_replan
from fleet.operator.figures.plot import plot_plan
from fleet.operator.formats.plan_json import plan_to_dict
from fleet.operator.scenarios.scenario import Scenario, bundled_names, load_bundled, load_scenario

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "fleet" / "scenarios"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def fleet(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fleet.cli.main", *args], capture_output=True,
                          text=True, timeout=60, cwd=cwd)


def check_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    assert 600 <= width <= 4000 and 600 <= height <= 4000
    assert 20_000 < len(data) < 5_000_000


def check_plan(obj: dict[str, Any], sc: Scenario, *, repaired: bool) -> None:
    """The plan file's invariants: legs chain in order, lengths add up, every leg is clear."""
    n = len(sc.targets)
    order, legs, unreachable = obj["order"], obj["legs"], obj["unreachable"]
    assert sorted(order + unreachable) == list(range(n))
    assert obj["status"] in ("exact", "partial", "final_unreachable")
    assert (obj["status"] == "partial") == (bool(unreachable) and
                                           obj["status"] != "final_unreachable")
    begin: tuple[float, float] = (sc.start if obj["escape"] is None
                                  else (obj["escape"][1][0], obj["escape"][1][1]))
    if obj["escape"] is not None:
        assert tuple(obj["escape"][0]) == sc.start
    stops: list[tuple[float, float]] = [begin, *(sc.targets[t] for t in order)]
    ids: list[int | None] = [None, *order]
    if obj["status"] != "final_unreachable":
        stops.append(sc.final)
        ids.append(None)
    assert len(legs) == len(stops) - 1
    zones = sc.zones + sc.new_zones if repaired else sc.zones
    shapes = [z.inflated(sc.margin) for z in zones if z.applies_at(sc.altitude_m)]
    union = shapely.union_all(shapes) if shapes else None
    box = (shapely.box(sc.bounds.xmin, sc.bounds.ymin, sc.bounds.xmax, sc.bounds.ymax)
           if sc.bounds is not None else None)
    total = 0.0
    for k, leg in enumerate(legs):
        wps = [tuple(w) for w in leg["waypoints"]]
        assert len(wps) >= 2
        assert wps[0] == stops[k] and wps[-1] == stops[k + 1], f"leg {k} does not join its stops"
        assert (leg["from"], leg["to"]) == (ids[k], ids[k + 1])
        length = sum(math.dist(wps[i], wps[i + 1]) for i in range(len(wps) - 1))
        assert math.isclose(leg["length"], length, rel_tol=1e-9, abs_tol=1e-9)
        total += leg["length"]
        for i in range(len(wps) - 1):
            if wps[i] == wps[i + 1]:
                continue
            seg = LineString([wps[i], wps[i + 1]])
            if union is not None:
                assert not shapely.relate_pattern(seg, union, "T********"), \
                    f"leg {k} segment {i} enters a zone"
            if box is not None:
                assert shapely.covered_by(seg, box)
    if obj["escape"] is not None:
        total += math.dist(*obj["escape"])
    assert math.isclose(obj["length"], total, rel_tol=1e-9)
    assert obj["plan_ms"] >= 0
    if repaired:
        rep = obj["repair"]
        assert sorted(rep["kept"] + rep["recomputed"]) == list(range(len(legs)))
        assert rep["repair_ms"] >= 0
    else:
        assert "repair" not in obj
    if sc.target_ids is not None:
        assert obj["target_ids"] == list(sc.target_ids)


def test_plan_command_writes_a_clear_plan_and_a_figure(tmp_path: Path) -> None:
    out, fig = tmp_path / "plan.json", tmp_path / "fig.png"
    res = fleet("plan", str(SCENARIOS / "fig7a.json"), "--out", str(out), "--plot", str(fig))
    assert res.returncode == 0, res.stderr
    assert "fig7a" in res.stdout and "length" in res.stdout
    obj = json.loads(out.read_text())
    sc = load_bundled("fig7a")
    check_plan(obj, sc, repaired=False)
    assert obj["status"] == "exact" and obj["ordering"] == "paper"
    assert any(len(leg["waypoints"]) > 2 for leg in obj["legs"])  # it does go around zones
    check_png(fig)


def test_replan_command_repairs_only_the_cut_legs(tmp_path: Path) -> None:
    out, fig = tmp_path / "replan.json", tmp_path / "replan.png"
    res = fleet("replan", str(SCENARIOS / "fig7a.json"), "--out", str(out), "--plot", str(fig),
                "--ordering", "best")
    assert res.returncode == 0, res.stderr
    obj = json.loads(out.read_text())
    sc = load_bundled("fig7a")
    check_plan(obj, sc, repaired=True)
    assert obj["ordering"] == "best"
    first = plan_to_dict(run_plan(sc, "best").first, sc, 0.0)
    rep = obj["repair"]
    assert rep["recomputed"], "the new zones cut at least one leg"
    assert rep["kept"]
    old = [leg["waypoints"] for leg in first["legs"]]
    for k in rep["kept"]:
        assert obj["legs"][k]["waypoints"] in old
    assert obj["length"] >= first["length"] - 1e-9  # adding zones never shortens the mission
    check_png(fig)


def test_plan_to_stdout_and_the_human_summary(tmp_path: Path) -> None:
    res = fleet("plan", "fig7b", "--out", "-")
    assert res.returncode == 0, res.stderr
    obj = json.loads(res.stdout)
    check_plan(obj, load_bundled("fig7b"), repaired=False)
    assert "fig7b: plan" in res.stderr


@pytest.mark.parametrize("name", sorted(set(bundled_names())))
def test_every_bundled_scenario_plans_and_replans_clear(name: str) -> None:
    sc = load_bundled(name)
    done = run_replan(sc)
    check_plan(plan_to_dict(done.first, sc, done.plan_ms), sc, repaired=False)
    obj = done.to_dict()
    check_plan(obj, sc, repaired=True)
    assert obj["repair"]["recomputed"], f"{name}: the new zones should cut some leg"


def test_demo_json_from_another_directory(tmp_path: Path) -> None:
    res = fleet("demo", "--offline", "--out-dir", "demo-out", "--json", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    out = tmp_path / "demo-out"
    assert summary["scenario"] == "fig7a"
    assert summary["targets"] == 5
    assert summary["replan"]["recomputed"]
    assert sorted(summary["replan"]["kept"] + summary["replan"]["recomputed"]) == list(
        range(summary["replan"]["legs"]))
    sc = load_bundled("fig7a")
    check_plan(json.loads((out / "plan.json").read_text()), sc, repaired=False)
    check_plan(json.loads((out / "replan.json").read_text()), sc, repaired=True)
    check_png(out / "fig7a.png")


def test_demo_human_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--offline", "--out-dir", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "fig7a" in text and "kept" in text and "recomputed" in text and " ms" in text
    assert (tmp_path / "fig7a.png").is_file()


def test_unreachable_targets_are_reported_not_failures(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "s.json"
    f.write_text(json.dumps({"start": [0, 0], "final": [10, 10], "bounds": [0, 0, 10, 10],
                             "targets": [{"id": "in", "xy": [5, 5]}, {"id": "ok", "xy": [8, 2]}],
                             "zones": [{"rect": [4, 4, 6, 6]}],
                             "new_zones": [{"circle": {"center": [8, 2], "radius": 1}}]}))
    out, fig = tmp_path / "p.json", tmp_path / "p.png"
    assert main(["replan", str(f), "--out", str(out), "--plot", str(fig)]) == 0
    obj = json.loads(out.read_text())
    assert obj["unreachable"] == [0, 1] and obj["status"] == "partial"
    assert "unreachable targets: in, ok" in capsys.readouterr().err
    check_png(fig)


#: (scenario file text or None for a missing file, what the one-line error must contain)
CLI_BAD: list[tuple[str | None, str]] = [
    (None, "scenario file not found"),
    ("{not json", "not valid JSON"),
    ('{"final": [1, 1], "targets": []}', "scenario.start: missing required field"),
    ('{"start": [0, 0], "final": [1, 1], "targets": [], '
     '"zones": [{"rect": [0, 0, 1, 1]}, {"rect": [0, 0, 1, 1]}, {"rect": [3, 0, 2, 1]}]}',
     "scenario.zones[2].rect: xmin must be < xmax"),
    ('{"start": [0, 0], "final": [1, 1], "targets": [[NaN, 1]]}', "scenario.targets[0][0]"),
    ('{"start": [0, 0], "final": [1, 1], "targets": [], "zones": [{"polygon": '
     '[[0, 0], [2, 2], [2, 0], [0, 2]]}]}', "scenario.zones[0].polygon: self-intersecting"),
    ('{"start": [0, 0], "final": [1, 1], "targets": [], "new_zones": [{"circle": '
     '{"center": [0, 0], "radius": 0}}]}', "scenario.new_zones[0].circle.radius: must be > 0"),
    ('{"start": [0, 0], "final": [1, 1], "targets": [], "orderng": "best"}',
     "scenario.orderng: unknown key"),
    ('{"start": [0, 0], "final": "home", "targets": []}', "scenario.final: expected a list"),
]


@pytest.mark.parametrize(("text", "fragment"), CLI_BAD,
                         ids=[f"cli_bad{i}" for i in range(len(CLI_BAD))])
@pytest.mark.parametrize("command", ["plan", "replan"])
def test_bad_scenario_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                           command: str, text: str | None,
                                           fragment: str) -> None:
    f = tmp_path / "bad.json"
    if text is not None:
        f.write_text(text)
    out = tmp_path / "out.json"
    assert main([command, str(f), "--out", str(out), "--plot", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and fragment in err
    assert err.count("\n") == 1
    assert not out.exists()


def test_bad_input_through_the_real_command_has_no_traceback(tmp_path: Path) -> None:
    f = tmp_path / "bad.json"
    f.write_text('{"start": [0, 0], "final": [1, 1], "targets": [], '
                 '"zones": [{"rect": [0, 0, 1, 1]}, {"rect": [0, 0, 1, 1]}, '
                 '{"rect": [3, 0, 2, 1]}]}')
    res = fleet("plan", str(f), "--out", str(tmp_path / "o.json"))
    assert res.returncode == 2
    assert res.stderr == "error: scenario.zones[2].rect: xmin must be < xmax (got 3 and 2)\n"
    res = fleet("replan", str(tmp_path / "nope.json"), "--out", str(tmp_path / "o.json"))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.startswith("error: scenario file not found")


def test_usage_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["plan", "fig7a"])  # --out is required
    assert info.value.code == 2
    with pytest.raises(SystemExit) as info:
        main(["plan", "fig7a", "--out", "x.json", "--ordering", "random"])
    assert info.value.code == 2
    capsys.readouterr()


def test_unwritable_output_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["plan", "fig7a", "--out", str(blocker / "plan.json")]) == 1
    assert capsys.readouterr().err.startswith("error: cannot write plan")


def test_replan_with_the_start_inside_a_new_zone_escapes(tmp_path: Path) -> None:
    f = tmp_path / "esc.json"
    f.write_text(json.dumps({
        "name": "escape", "bounds": [0, 0, 50, 50], "start": [6, 6], "final": [45, 45],
        "targets": [[20, 40], [40, 10], {"id": "boxed", "xy": [30, 30]}],
        "zones": [{"rect": [25, 15, 35, 25]}, {"circle": {"center": [30, 30], "radius": 3}}],
        "new_zones": [{"rect": [2, 2, 10, 9]}]}))
    out, fig = tmp_path / "p.json", tmp_path / "p.png"
    assert main(["replan", str(f), "--out", str(out), "--plot", str(fig)]) == 0
    obj = json.loads(out.read_text())
    assert obj["escape"] == [[6.0, 6.0], [6.0, 9.0]]
    assert obj["unreachable"] == [2] and obj["target_ids"] == ["T0", "T1", "boxed"]
    assert 0 in obj["repair"]["recomputed"]
    check_plan(obj, load_scenario(f), repaired=True)
    check_png(fig)


def test_city_figure_with_altitude_bands_and_margin(tmp_path: Path) -> None:
    sc = load_bundled("city")
    done = run_replan(sc)
    plot_plan(tmp_path / "city.png", sc, done.final, original=done.first)
    plot_plan(tmp_path / "city_plan.png", sc, done.first)
    check_png(tmp_path / "city.png")
    check_png(tmp_path / "city_plan.png")
