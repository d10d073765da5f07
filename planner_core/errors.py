"""One base class for the planner's exceptions.

Exceptions are for bad input and bugs; planning outcomes (unreachable target, start inside a
zone) are statuses on the returned plan, never exceptions.
"""

from __future__ import annotations


class PlannerError(Exception):
    """Base class of every exception raised by ``planner_core``."""


class InvalidZoneError(PlannerError, ValueError):
    """A zone's geometry or altitude band is unusable (NaN, self-intersecting, radius <= 0...)."""


class InvalidProblemError(PlannerError, ValueError):
    """A planning problem is malformed (NaN coordinates, bad bounds, unknown ordering...)."""
