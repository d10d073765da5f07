"""Per-UAV agents (planner agent, MAVSDK vehicle agent).

Started as processes (``python -m agents.planner``), never imported by ``fleet``.
"""
