"""The fleet: the wire contract, the fleet-level services and the operator side.

Subpackages keep the rooms apart:

- ``fleet.contract``: messages, key expressions, bus session helpers, geodesy, the exit codes
  and error base of every entry point, where clients find a fleet (``endpoint``);
- ``fleet.security``: credentials, router configs and the ACL (imports only the contract);
- ``fleet.services``: the map service and its store (later: the coordinator);
- ``fleet.operator``: scenario files, plots, the commands behind the ``fleet`` CLI;
- ``fleet.cli``: the ``fleet`` entry point, its subcommand registry and flag types.

``fleet`` depends on ``planner_core`` and never on ``agents`` or ``sim_agents``.
"""
