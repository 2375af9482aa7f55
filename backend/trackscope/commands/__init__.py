"""Subcommands of the `trackscope` command line."""
