"""Simulated vehicle agents and the emulated autopilot. Started as processes, never imported by ``fleet``."""
