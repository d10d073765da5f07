"""The MAVSDK vehicle agent: the shared vehicle agent (``fleet.vehicle.agent``) flying a PX4
autopilot (or the emulated one of ``sim_agents.autopilot``) through its MAVSDK driver
(``link.Link``). The only importer of ``mavsdk`` among the agents."""
