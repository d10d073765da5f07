"""The map lease: how long a map holder may trust that it knows every zone (pure: no clock).

The map service publishes a :class:`~fleet.contract.messages.MapHeartbeat` (revision, digest,
time, the fleet's lease) on ``map/heartbeat`` every ``heartbeat_s`` (0.5 s by default). A
holder (vehicle, planner) feeds every heartbeat it hears into :meth:`MapLease.heard` with its
*own* monotonic reception time (clocks of other hosts are never compared), and every map state
it applies into :meth:`MapLease.applied`.

The lease is **renewed only by a heartbeat whose revision the holder has applied** (same
digest when both are known): hearing "the map is at revision 12" while holding revision 11
does not renew it; once revision 12 is applied, that heartbeat's reception time renews it. So:

- ``fresh(now)`` ⇔ ``now < expires_at()``, where ``expires_at()`` is the reception time of the
  newest heartbeat covered by the applied map, plus ``duration_s``;
- while fresh, the holder's map contains every change the map service had committed before
  it sent a heartbeat that reached the holder less than ``duration_s`` ago: **the map a fresh
  holder flies on is at most ``duration_s`` + one-way latency old**;
- after an expiry the lease becomes fresh again only with the latest revision heard (a
  partition heals: heartbeats of revision R arrive at once, the lease stays expired until
  revision R is applied), never by an old heartbeat (revisions heard never go back).

A holder that never heard a heartbeat is not fresh. The holder must act at ``expires_at()``
even if nothing else happens: an event-driven loop wakes up at :meth:`MapLease.deadline`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pydantic import ValidationError

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.rejections import Rejections, validation_reason

#: Default lease (seconds): six missed heartbeats at the default 0.5 s period.
DEFAULT_LEASE_S = 3.0
#: Default heartbeat period of the map service (seconds); must stay well below the lease.
DEFAULT_HEARTBEAT_S = 0.5
#: Heartbeats above the applied revision remembered while catching up (oldest dropped).
_MAX_PENDING = 64


@dataclass
class MapLease:
    """One holder's lease on the map. Times are the holder's monotonic seconds."""

    duration_s: float = DEFAULT_LEASE_S
    _expires_at: float | None = None
    _heard_revision: int = -1  # the newest revision any heartbeat announced
    _heard_at: float | None = None  # when the newest heartbeat arrived
    _applied_revision: int = -1
    _applied_digest: str = ""
    #: revision -> (latest reception time, digest) of heartbeats not yet covered
    _pending: dict[int, tuple[float, str]] = field(default_factory=dict)
    _diverged: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"a map lease must be a positive number of seconds, "
                             f"not {self.duration_s!r}")

    # --- inputs -----------------------------------------------------------------------
    def heard(self, revision: int, digest: str, now: float) -> None:
        """A heartbeat "the map is at ``revision`` (``digest``)" arrived at ``now``."""
        if revision < self._heard_revision:
            return  # older than one already heard (a replay): proves nothing about now
        self._heard_revision = revision
        self._heard_at = now if self._heard_at is None else max(self._heard_at, now)
        previous = self._pending.get(revision)
        self._pending[revision] = (max(now, previous[0]) if previous else now, digest)
        while len(self._pending) > _MAX_PENDING:
            del self._pending[min(self._pending)]
        self._renew()

    def applied(self, revision: int, digest: str = "") -> None:
        """The holder now flies on the map at ``revision`` (``digest``)."""
        self._applied_revision = revision
        self._applied_digest = digest
        self._renew()

    def _renew(self) -> None:
        covered = [rev for rev in self._pending if rev <= self._applied_revision]
        for rev in covered:
            at, digest = self._pending.pop(rev)
            if rev == self._applied_revision and digest and self._applied_digest \
                    and digest != self._applied_digest:
                self._diverged = True  # same revision, another history: no renewal
                continue
            if rev == self._applied_revision:
                self._diverged = False
            until = at + self.duration_s
            self._expires_at = until if self._expires_at is None else max(self._expires_at,
                                                                          until)

    # --- queries ----------------------------------------------------------------------
    def fresh(self, now: float) -> bool:
        return self._expires_at is not None and now < self._expires_at

    def expires_at(self) -> float | None:
        """When the lease runs out (holder's monotonic seconds); None: it never started."""
        return self._expires_at

    def deadline(self, now: float) -> float | None:
        """The next moment ``fresh`` changes by itself (for an event-driven loop): the expiry
        while fresh, else None (only an input can renew it)."""
        return self._expires_at if self.fresh(now) else None

    @property
    def heard_revision(self) -> int:
        return self._heard_revision

    @property
    def applied_revision(self) -> int:
        return self._applied_revision

    def reason(self, now: float) -> str:
        """Why the lease is not fresh ("" while it is), for telemetry and logs; the same text
        for as long as the same cause lasts."""
        if self.fresh(now):
            return ""
        if self._heard_at is None:
            return "map lease: no map heartbeat heard yet"
        if self._diverged:
            return (f"map lease: the map service's digest at revision {self._applied_revision} "
                    "differs from ours")
        if now - self._heard_at >= self.duration_s:  # stable text: it names a hold
            return f"map lease expired: no map heartbeat for {self.duration_s:g} s"
        return (f"map lease expired: map revision {self._heard_revision} announced, "
                f"revision {self._applied_revision} applied")


def hear_heartbeat(lease: MapLease, raw: bytes, heard_at: float, *, fleet: str,
                   rejections: Rejections, lease_s_fixed: bool) -> wire.MapHeartbeat | None:
    """Feed one ``map/heartbeat`` payload, received at ``heard_at`` (the holder's monotonic
    clock), into ``lease``: a malformed one or another fleet's is counted in ``rejections``
    and changes nothing (None). The fleet's lease duration comes with each heartbeat unless the
    holder fixed its own (``lease_s_fixed``). Returns the heartbeat taken."""
    key = keys.map_heartbeat(fleet)
    try:
        beat = wire.MapHeartbeat.model_validate_json(raw)
    except ValidationError as error:
        rejections.reject(key, "map heartbeat", validation_reason(error))
        return None
    if beat.fleet != fleet:
        rejections.reject(key, "map heartbeat", f"for fleet {beat.fleet}, not {fleet}")
        return None
    if not lease_s_fixed:
        lease.duration_s = beat.lease_s
    lease.heard(beat.revision, beat.digest, heard_at)
    return beat
