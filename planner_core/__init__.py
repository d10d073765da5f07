"""planner_core: exact mission planning around no-fly zones (pure: numpy, shapely, scipy).

scipy gives the compiled kernels of the field's visibility graph: multi-source Dijkstra
(``scipy.sparse.csgraph``) and the corners' k-d tree (``scipy.spatial``).

The public surface::

    Zone.rect / Zone.polygon / Zone.disc     no-fly zones (exact polygons, optional band)
    Problem, plan(problem) -> Plan           order the targets, route every leg exactly
    ZoneChange, repair(plan, change, position=None) -> Plan   keep valid legs, fix the rest
    route(field, a, b) -> Route | None       one leg on a lazily grown visibility graph
    ObstacleField                            the union of zones and its exact clearance tests
    graph_of(field) -> VisibilityGraph        the field's reduced visibility graph (cached)
    StopPaths(graph, points)                 exact shortest paths between every pair of points
"""

import sys
from importlib import import_module
from types import ModuleType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from planner_core.errors import InvalidProblemError, InvalidZoneError, PlannerError
    from planner_core.field import Bounds, ObstacleField
    from planner_core.graph import StopPaths, VisibilityGraph, graph_fits, graph_of
    from planner_core.planner import ORDERINGS, Leg, Plan, PlanStatus, Problem, RepairReport, plan
    from planner_core.repair import ZoneChange, repair
    from planner_core.router import Route, route
    from planner_core.zones import Zone

#: Where each public name lives. Imported on first use (PEP 562), so a process that needs only
#: the zones (the vehicles' safety rule) does not load the planner's compiled kernels (scipy).
_HOME = {
    "InvalidProblemError": "errors", "InvalidZoneError": "errors", "PlannerError": "errors",
    "Bounds": "field", "ObstacleField": "field",
    "StopPaths": "graph", "VisibilityGraph": "graph", "graph_fits": "graph",
    "graph_of": "graph",
    "ORDERINGS": "planner", "Leg": "planner", "Plan": "planner", "PlanStatus": "planner",
    "Problem": "planner", "RepairReport": "planner", "plan": "planner",
    "ZoneChange": "repair", "repair": "repair",
    "Route": "router", "route": "router",
    "Zone": "zones",
}


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module 'planner_core' has no attribute {name!r}")
    value = getattr(import_module(f"planner_core.{home}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOME))


class _Package(ModuleType):
    """``planner_core.repair`` is both a submodule and a public function: importing the
    submodule sets the package attribute to the module; keep the function there instead (the
    eager ``from planner_core.repair import repair`` used to rebind it the same way)."""

    def __setattr__(self, name: str, value: Any) -> None:
        if isinstance(value, ModuleType) and _HOME.get(name) == name:
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


__all__ = [
    "ORDERINGS",
    "Bounds",
    "InvalidProblemError",
    "InvalidZoneError",
    "Leg",
    "ObstacleField",
    "Plan",
    "PlanStatus",
    "PlannerError",
    "Problem",
    "RepairReport",
    "Route",
    "StopPaths",
    "VisibilityGraph",
    "Zone",
    "ZoneChange",
    "graph_fits",
    "graph_of",
    "plan",
    "repair",
    "route",
]
