"""The bus contract: what every fleet process agrees on.

- ``fleet.contract.messages``: every message (pydantic v2, ``extra="forbid"``, ``kind``,
  ``schema_version``) and the zone model; :func:`~fleet.contract.messages.parse_message`;
- ``fleet.contract.keys``: every Zenoh key expression, under ``fleet/<fleet name>/``;
- ``fleet.contract.bus``: the shared bus flags and opening a session from them;
- ``fleet.contract.geodesy``: WGS84 (lon, lat) ⇄ the local east/north metric frame;
- ``fleet.contract.zone_formats``: GeoJSON and ED-269 zone files → zones.

Examples of every message: ``tests/contract_examples/``. Reference: ``docs/mapservice.md``.
"""
