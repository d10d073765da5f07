"""Fleet-level services (each its own process) and their clients.

- ``fleet.services.mapservice``: the map service, sole owner of the zone set;
- ``fleet.services.zone_store``: its SQLite journal and zone table;
- ``fleet.services.zone_validation``: decoding and checking edit requests (pure);
- ``fleet.services.map_client``: :class:`MapClient` (edits, snapshot, status) and
  :class:`MapSubscriber` (the zone set in revision order, with recovery), for any process.
"""
