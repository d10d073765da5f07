"""What every vehicle agent shares, whatever drives it (the kinematic sim or MAVSDK → PX4).

``rules``: the pure vehicle rules (path flattening, the zone view, clearance, join, hold,
lease hold); ``agent``: the one vehicle agent (its control logic, with ``mission`` building
and the ``states`` machines), flying a ``driver.VehicleDriver``. Below both agents: ``fleet``
never imports ``agents``, ``sim_agents`` or ``mavsdk``.
"""
