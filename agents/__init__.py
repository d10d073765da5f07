"""Per-UAV agents (planner agent, MAVSDK vehicle agent). Started as processes, never imported by ``fleet``."""
