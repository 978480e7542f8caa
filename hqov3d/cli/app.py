"""The ``hqov3d`` Typer application and its entry point: a user's mistake (bad data, an unknown class, a bad
config) is one logged line and exit status 2, never a traceback."""
from __future__ import annotations

import errno
import logging
import sys
from typing import Annotated

import typer

from hqov3d.errors import ConfigError, DataError, UnknownClassError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="High-quality 3D box pseudo-labels for unannotated classes (HQ-OV3D).")
log = logging.getLogger("hqov3d")


@app.callback()
def main_options(verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", datefmt="%H:%M:%S")


def fail_if_nothing_worked(summary, command: str) -> None:
    """Exit 1 when every frame of a run (its :class:`~hqov3d.data.run_summary.RunSummary`) failed: a run that made
    nothing must not look like a success."""
    if summary.frames and len(summary.failed) == summary.frames:
        typer.echo(f"{command}: every one of the {summary.frames} frames failed, e.g. "
                   f"{next(iter(summary.failed.values()))}", err=True)
        raise typer.Exit(1)


def main() -> None:
    try:
        app()
    except (DataError, UnknownClassError, ConfigError) as exc:
        log.error("%s", exc)
        sys.exit(2)
    except OSError as exc:
        if exc.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM):
            raise
        log.error("%s: %s (nothing half-written is left; the run resumes once this is fixed)",
                  exc.filename or "writing", exc.strerror or exc)
        sys.exit(2)
