"""The MAVSDK vehicle agent: flies its planner's paths on a PX4 autopilot (or the emulated one of
``sim_agents.autopilot``). The only importer of ``mavsdk`` among the agents."""
