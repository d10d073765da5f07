"""The map's digest chain: every committed change is bound to the whole history before it.

``digest(R) = sha256(digest(R-1) || canonical JSON of change R without its digest)`` (hex), with
``digest(0) = GENESIS``. Canonical JSON: the change's JSON form (pydantic ``mode="json"``) with
sorted keys, no spaces, UTF-8. The map service stamps each change with its digest; the snapshot
and the status carry the digest of their revision, so a subscriber checks that a change chains
onto the state it holds, and its audit compares digests, not just revision numbers.

A digest is not a signature (anyone who has seen the chain can extend it): it makes a forged or
conflicting change *detectable* against the service's own snapshot and status; who may publish
changes at all is the ACL's job (:mod:`fleet.security.acl`).
"""

from __future__ import annotations

import hashlib
import json

from fleet.contract.messages import MapChange

GENESIS = "0" * 64


def canonical_change(change: MapChange) -> bytes:
    body = change.model_dump(mode="json", exclude={"digest"})
    return json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()


def chain(previous_digest: str, change: MapChange) -> str:
    """The digest of ``change`` applied on a state whose digest is ``previous_digest``."""
    return hashlib.sha256(previous_digest.encode() + b"\n" + canonical_change(change)).hexdigest()


def stamp(previous_digest: str, change: MapChange) -> MapChange:
    return change.model_copy(update={"digest": chain(previous_digest, change)})


def chains(previous_digest: str, change: MapChange) -> bool:
    """Whether ``change`` carries the digest that follows ``previous_digest``."""
    return change.digest == chain(previous_digest, change)
