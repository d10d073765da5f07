"""One module per ``fleet`` subcommand (``<name>_cmd``), each runnable alone with
``python -m fleet.operator.commands.<name>_cmd`` (see ``command``)."""
