"""``fleet up``'s engine: the process supervisor, the launcher (:class:`launcher.FleetRun`),
the recorder of what the fleet publishes, and the run summary with its checks (incursions,
separation)."""
