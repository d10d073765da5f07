"""Simulated vehicle agents and the emulated autopilot.

Started as processes (``python -m sim_agents.vehicle``), never imported by ``fleet``.
"""
