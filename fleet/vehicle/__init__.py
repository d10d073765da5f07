"""What every vehicle agent shares, whatever drives it (the kinematic sim or MAVSDK → PX4).

``rules``: the pure vehicle rules (path flattening, the zone view, clearance, join, hold,
lease hold). Below both agents: ``fleet`` never imports ``agents`` or ``sim_agents``.
"""
