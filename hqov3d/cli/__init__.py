"""Command line: a thin layer over the package (``hqov3d --help``)."""
from hqov3d.cli import data_commands, review_command, run_commands  # noqa: F401  (the commands register themselves on ``app``)
from hqov3d.cli.app import app, main

__all__ = ["app", "main"]
