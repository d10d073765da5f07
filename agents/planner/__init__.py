"""The planner agent: one process per UAV that plans its mission and repairs only the legs a
zone change affects. Run it with ``python -m agents.planner --uav ID``."""
