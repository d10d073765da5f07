"""The fleet: the wire contract, the fleet-level services and the operator side.

Subpackages keep the rooms apart:

- ``fleet.contract``: messages, key expressions, bus session helpers, geodesy;
- ``fleet.services``: the map service and its store (later: the coordinator);
- ``fleet.operator``: scenario files, plots, the commands behind the ``fleet`` CLI;
- ``fleet.cli``: the ``fleet`` entry point and its subcommand registry.

``fleet`` depends on ``planner_core`` and never on ``agents`` or ``sim_agents``.
"""
