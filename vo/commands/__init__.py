"""Subcommands of `kartvo`, one module each (loaded lazily through entry points)."""
