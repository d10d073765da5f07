"""The simulated vehicle agent: ``python -m sim_agents.vehicle --uav ID [flags]``.

Modules: ``kinematics`` (pure point-mass motion along a polyline), ``safety`` (pure: the
hold-before-zone rule, with its guarantees), ``route`` (a planner path as a flown polyline, and
how to join it mid-flight), ``flight`` (the pure state machine), ``node`` (the bus wiring).
"""
