"""Commands a person runs: the ``casterbrake`` console command and its subcommands."""
