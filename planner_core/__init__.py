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

from planner_core.errors import InvalidProblemError, InvalidZoneError, PlannerError
from planner_core.field import Bounds, ObstacleField
from planner_core.graph import StopPaths, VisibilityGraph, graph_fits, graph_of
from planner_core.planner import ORDERINGS, Leg, Plan, PlanStatus, Problem, RepairReport, plan
from planner_core.repair import ZoneChange, repair
from planner_core.router import Route, route
from planner_core.zones import Zone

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
