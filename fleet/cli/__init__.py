"""The ``fleet`` command line: one entry point, subcommands registered by module."""
