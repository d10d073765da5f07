"""An emulated PX4-like autopilot built from MAVSDK's server plugins, for tests of the MAVSDK
vehicle agent without PX4 (``python -m sim_agents.autopilot``)."""
