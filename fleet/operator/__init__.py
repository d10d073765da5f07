"""The operator side of the fleet, by concern: ``commands`` (one module per ``fleet``
subcommand), ``launch`` (``fleet up``: supervisor, launcher, recorder, summary and its checks),
``scenarios`` (planner and fleet scenario files), ``figures`` (plan and run plots) and
``formats`` (plan JSON, ground-control exports)."""
