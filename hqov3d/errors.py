"""The errors a user's mistake raises (the CLI prints them as one line and exits 2, no traceback). Every package
may raise them, so they live below all of them."""
from __future__ import annotations

from pathlib import Path


class DataError(ValueError):
    """Input data that cannot be used as it is; the message names the file and, where known, the frame.

    Attributes:
        path: the offending file (or dataset root), if known.
        frame: the frame id / sample token, if known.
        reason: the bare reason without location.
    """

    def __init__(self, reason: str, path: str | Path | None = None, frame: str | None = None):
        self.reason = reason
        self.path = None if path is None else str(path)
        self.frame = frame
        where = []
        if self.path is not None:
            where.append(self.path)
        if frame is not None:
            where.append(f"frame {frame}")
        super().__init__(f"{': '.join(where)}: {reason}" if where else reason)


class ConfigError(ValueError):
    """A bad config file, ``--set`` key or value."""


class UnknownClassError(ValueError):
    """A class name the data or the size priors do not know; the message lists what is known."""
