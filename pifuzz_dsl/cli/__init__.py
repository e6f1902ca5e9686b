"""The `pifuzz` command line. Each module registers its own sub-commands on the app."""
