"""Subcommands of seagr-host, one module each, found by seagr.cli (HELP, add_arguments, run)."""
