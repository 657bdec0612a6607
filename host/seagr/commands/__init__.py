"""Subcommands of seagr-host, one module each (registered in seagr.cli.COMMANDS)."""
