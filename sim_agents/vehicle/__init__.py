"""The simulated vehicle: ``python -m sim_agents.vehicle --uav ID [flags]``.

Modules: ``kinematics`` (pure point-mass motion along a polyline, exact between events) and
``driver`` (``KinematicDriver``: those kinematics behind the ``fleet.vehicle.driver``
interface, flown by the one vehicle agent, ``fleet.vehicle.agent``, as the MAVSDK vehicle is).
"""
