"""Golden scenarios: frozen inputs and expected results in ``tests/golden/*.json``.

The expected leg lengths, unreachable targets, escape points and kept/recomputed legs after
each zone change were computed once with the brute-force reference
(``python -m tests.test_planner_golden`` rewrites them; review the diff before committing).
Each test plans with ``ordering="fixed"`` (so the numbers do not depend on the ordering
heuristic), compares with the frozen numbers, re-checks every invariant against the
reference, and for ``best`` checks its tour against ``paper``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
import shapely
from shapely.geometry import Point

from planner_core import Bounds, Plan, Problem, Zone, ZoneChange, plan, repair
from tests.planner_reference import ReferenceField, check_plan

GOLDEN = Path(__file__).parent / "golden"
TOL = 1e-6


def zone_of(d: dict[str, Any]) -> Zone:
    band = {"floor_m": d.get("floor", -math.inf), "ceiling_m": d.get("ceiling", math.inf)}
    if d["kind"] == "rect":
        return Zone.rect(d["id"], *d["xy"], **band)
    if d["kind"] == "disc":
        return Zone.disc(d["id"], d["center"], d["radius"], **band)
    return Zone.polygon(d["id"], d["points"], **band)


def problem_of(s: dict[str, Any], ordering: str = "fixed") -> Problem:
    b = s.get("bounds")
    return Problem(tuple(s["start"]), tuple(s["final"]), tuple(map(tuple, s["targets"])),
                   tuple(zone_of(z) for z in s["zones"]), bounds=Bounds(*b) if b else None,
                   margin_m=s.get("margin", 0.0), altitude_m=s.get("altitude"),
                   ordering=ordering)


def summary(p: Plan) -> dict[str, Any]:
    return {"order": list(p.order), "unreachable": list(p.unreachable),
            "status": p.status.name, "escape": [list(x) for x in p.escape] if p.escape else None,
            "leg_lengths": [lg.length for lg in p.legs]}


def scenarios() -> list[str]:
    return sorted(f.stem for f in GOLDEN.glob("*.json"))


def load(name: str) -> dict[str, Any]:
    return json.loads((GOLDEN / f"{name}.json").read_text())


def test_golden_files_exist() -> None:
    names = set(scenarios())
    assert {"fig7a", "fig7b", "fig7c", "maze", "touching_overlapping", "circles", "u_shape",
            "sealed", "start_inside", "final_unreachable", "margin", "altitude",
            "bounds"} <= names


@pytest.mark.parametrize("name", scenarios())
def test_golden_plan(name: str) -> None:
    s = load(name)
    p = plan(problem_of(s))
    got, want = summary(p), s["expect"]
    assert got["order"] == want["order"]
    assert got["unreachable"] == want["unreachable"]
    assert got["status"] == want["status"]
    if want["escape"] is None:
        assert got["escape"] is None
    else:
        flat = [c for xy in got["escape"] for c in xy]
        assert flat == pytest.approx([c for xy in want["escape"] for c in xy], abs=1e-9)
    assert got["leg_lengths"] == pytest.approx(want["leg_lengths"], abs=TOL)
    check_plan(p)


@pytest.mark.parametrize("name", [n for n in scenarios() if load(n).get("changes")])
def test_golden_repair(name: str) -> None:
    s = load(name)
    p = plan(problem_of(s))
    for step, ch in enumerate(s["changes"]):
        change = ZoneChange(added=tuple(zone_of(z) for z in ch["added"]),
                            removed=tuple(ch.get("removed", ())))
        r = repair(p, change)
        assert r.report is not None
        assert list(r.report.kept) == ch["expect"]["kept"], step
        assert list(r.report.recomputed) == ch["expect"]["recomputed"], step
        for k in r.report.kept:
            old = next(lg for lg in p.legs if (lg.frm, lg.to) == (r.legs[k].frm, r.legs[k].to))
            assert r.legs[k].waypoints == old.waypoints
        assert [lg.length for lg in r.legs] == pytest.approx(ch["expect"]["leg_lengths"],
                                                             abs=TOL)
        assert list(r.order) == ch["expect"]["order"]
        check_plan(r)
        p = r


# fig7c: before 92139a5 best returned (1,4,0,3,2) = 336.884 m > paper (0,4,1,2,3) = 336.826 m
@pytest.mark.parametrize("name", ["fig7a", "fig7b", "fig7c", "maze"])
def test_golden_best_not_worse_than_paper(name: str) -> None:
    s = load(name)
    best, paper = plan(problem_of(s, "best")), plan(problem_of(s, "paper"))
    assert best.length <= paper.length + 1e-9
    check_plan(best)
    check_plan(paper)


def test_golden_margin_keeps_distance_from_original_zones() -> None:
    s = load("margin")
    pb = problem_of(s)
    p = plan(pb)
    for lg in p.legs:
        line = shapely.LineString(lg.waypoints)
        for z in pb.zones:
            if z.circle is not None:
                (cx, cy), r = z.circle
                assert line.distance(Point(cx, cy)) - r >= pb.margin_m - 1e-9
            else:
                assert shapely.distance(line, z.shape) >= pb.margin_m - 1e-9


# -- regeneration --------------------------------------------------------------------------

def _rect(i: str, x0: float, y0: float, x1: float, y1: float, **kw: float) -> dict[str, Any]:
    return {"kind": "rect", "id": i, "xy": [x0, y0, x1, y1], **kw}


def _definitions() -> dict[str, dict[str, Any]]:
    fig_zones = [_rect("o1", 15, 20, 30, 35), _rect("o2", 40, 10, 55, 22),
                 _rect("o3", 45, 40, 60, 60), _rect("o4", 70, 25, 85, 40),
                 _rect("o5", 20, 60, 32, 80), _rect("o6", 65, 65, 80, 75),
                 _rect("o7", 35, 75, 45, 90), _rect("o8", 85, 80, 92, 92)]
    d: dict[str, dict[str, Any]] = {
        "fig7a": {"start": [5, 5], "final": [95, 95],
                  "targets": [[35, 30], [62, 30], [50, 70], [25, 50], [88, 60]],
                  "zones": fig_zones[:6],
                  "changes": [{"added": [_rect("n1", 42, 25, 48, 45),
                                         _rect("n2", 70, 55, 80, 62)]}]},
        "fig7b": {"start": [5, 95], "final": [95, 5],
                  "targets": [[20, 45], [40, 35], [65, 50], [90, 45], [55, 85]],
                  "zones": fig_zones,
                  "changes": [{"added": [_rect("n1", 28, 38, 34, 48)]},
                              {"added": [_rect("n2", 74, 42, 80, 52),
                                         _rect("n3", 10, 60, 30, 64)]}]},
        "fig7c": {"start": [50, 2], "final": [50, 98],
                  "targets": [[10, 10], [90, 10], [90, 90], [10, 90], [50, 35]],
                  "zones": [*fig_zones[:4], _rect("o9", 5, 40, 25, 55),
                            _rect("o10", 75, 45, 95, 55), _rect("o11", 40, 90, 60, 95)],
                  "changes": [{"added": [_rect("n1", 60, 5, 66, 20), _rect("n2", 86, 20, 96, 30),
                                         _rect("n3", 30, 86, 36, 96)]}]},
        "maze": {"start": [1, 1], "final": [19, 19], "targets": [[9, 1], [1, 19], [19, 1]],
                 "zones": [_rect("w0", 4, 0, 5, 8), _rect("w1", 4, 8, 12, 9),
                           _rect("w2", 12, 4, 13, 16), _rect("w3", 8, 12, 12, 13),
                           _rect("w4", 0, 12, 4, 13), _rect("w5", 16, 0, 17, 4),
                           _rect("w6", 16, 4, 20, 5), _rect("w7", 16, 16, 17, 20),
                           _rect("w8", 4, 16, 16, 17)],
                 "changes": [{"added": [_rect("gate", 17, 12, 20, 13)]}]},
        "touching_overlapping": {
            "start": [0, 5], "final": [20, 5], "targets": [[10, 10.5], [10, -0.5]],
            "zones": [_rect("a", 3, 0, 7, 10), _rect("b", 7, 0, 11, 10),  # shared edge
                      _rect("c", 10, 2, 15, 8), _rect("d", 15, 8, 17, 10)],  # overlap, pinch
        },
        "circles": {"start": [0, 0], "final": [30, 0], "targets": [[15, 6]],
                    "zones": [{"kind": "disc", "id": "c1", "center": [7, 0], "radius": 3},
                              {"kind": "disc", "id": "c2", "center": [15, 2], "radius": 2.5},
                              {"kind": "disc", "id": "c3", "center": [23, -1], "radius": 4}]},
        "u_shape": {"start": [-5, 3], "final": [10, 10], "targets": [[3, 4]],
                    "zones": [{"kind": "polygon", "id": "u",
                               "points": [[0, 0], [6, 0], [6, 6], [4, 6], [4, 2], [2, 2],
                                          [2, 6], [0, 6]]}]},
        "sealed": {"start": [0, 0], "final": [30, 30], "targets": [[15, 15], [25, 5]],
                   "zones": [_rect("s", 10, 10, 20, 11), _rect("n", 10, 19, 20, 20),
                             _rect("w", 10, 11, 11, 19), _rect("e", 19, 11, 20, 19)]},
        "start_inside": {"start": [12, 11], "final": [30, 0], "targets": [[0, 20]],
                         "zones": [_rect("z", 5, 5, 15, 15), _rect("z2", 14, 8, 25, 12)]},
        "final_unreachable": {"start": [0, 0], "final": [15, 15], "targets": [[25, 5]],
                              "zones": [_rect("s", 10, 10, 20, 11), _rect("n", 10, 19, 20, 20),
                                        _rect("w", 10, 11, 11, 19), _rect("e", 19, 11, 20, 19)]},
        "margin": {"start": [0, 0], "final": [40, 0], "targets": [[20, 6]], "margin": 1.5,
                   "zones": [_rect("r", 8, -4, 12, 4),
                             {"kind": "disc", "id": "c", "center": [20, 0], "radius": 3},
                             {"kind": "polygon", "id": "t",
                              "points": [[28, -5], [33, 0], [28, 5]]}]},
        "altitude": {"start": [0, 0], "final": [40, 0], "targets": [[20, 0]], "altitude": 50,
                     "zones": [_rect("low", 8, -4, 12, 4, floor=0, ceiling=40),
                               _rect("mid", 16, -4, 18, 4, floor=40, ceiling=60),
                               _rect("high", 26, -4, 30, 4, floor=60, ceiling=100),
                               _rect("all", 33, -1, 35, 1)]},
        "bounds": {"start": [1, 1], "final": [39, 1], "targets": [[20, 9], [20, 12]],
                   "bounds": [0, 0, 40, 10],
                   "zones": [_rect("wall", 10, -5, 12, 6), _rect("big", 25, 3, 30, 20)]},
    }
    return d


def _regenerate() -> None:  # pragma: no cover - run by hand
    GOLDEN.mkdir(exist_ok=True)
    for name, s in _definitions().items():
        pb = problem_of(s)
        ref = ReferenceField(pb.zones, pb.margin_m, pb.altitude_m, pb.bounds)
        p = plan(pb)
        check_plan(p, ref)
        exp = summary(p)
        begin = p.escape[1] if p.escape else pb.start
        stops = [begin, *(pb.targets[t] for t in p.order)]
        if exp["status"] != "FINAL_UNREACHABLE":
            stops.append(pb.final)
        exp["leg_lengths"] = [ref.shortest(stops[i], stops[i + 1])
                              for i in range(len(stops) - 1)]
        s = {**s, "expect": exp}
        for ch in s.get("changes", []):
            zones = {z.id: z for z in pb.zones}
            for z in ch["added"]:
                zones[z["id"]] = zone_of(z)
            new = Problem(pb.start, pb.final, pb.targets, tuple(zones.values()),
                          bounds=pb.bounds, margin_m=pb.margin_m, altitude_m=pb.altitude_m,
                          ordering="fixed")
            nref = ReferenceField(new.zones, new.margin_m, new.altitude_m, new.bounds)
            r = repair(p, ZoneChange(added=tuple(zone_of(z) for z in ch["added"])))
            check_plan(r, nref)
            old = {(lg.frm, lg.to): lg for lg in p.legs}
            kept = [k for k, lg in enumerate(r.legs) if (lg.frm, lg.to) in old
                    and nref.leg_clear(old[(lg.frm, lg.to)].waypoints)]
            nbegin = r.escape[1] if r.escape else new.start
            nst = [nbegin, *(new.targets[t] for t in r.order)]
            if r.status.name != "FINAL_UNREACHABLE":
                nst.append(new.final)
            ch["expect"] = {"kept": kept,
                            "recomputed": [k for k in range(len(r.legs)) if k not in kept],
                            "order": list(r.order),
                            "leg_lengths": [nref.shortest(nst[i], nst[i + 1])
                                            for i in range(len(nst) - 1)]}
            p, pb = r, new
        (GOLDEN / f"{name}.json").write_text(json.dumps(s, indent=1) + "\n")
        print(name, exp["status"], exp["unreachable"], [round(x, 3) for x in exp["leg_lengths"]],
              [c["expect"]["recomputed"] for c in s.get("changes", [])])


if __name__ == "__main__":  # pragma: no cover
    _regenerate()
