"""A class's size as a run used it, and where it came from: the record ``propose`` keeps in ``OUT/sizes.json`` and in
its run summary (``class_sizes``), which ``evaluate``'s report and every later command read back."""
from __future__ import annotations

from dataclasses import dataclass

#: Where a class's size came from: the built-in table, the user's ``priors``, the data (measured), the start it kept,
#: the 2D boxes of its detections (a class without a prior none of whose instances was well observed), or nowhere.
SOURCES = ("table", "user", "data", "start", "2D boxes", "none")


@dataclass
class ClassSize:
    """A class's size (l, w, h in metres) and where it came from: ``source`` one of :data:`SOURCES`, ``instances``
    the well-observed instances behind it, ``start`` the prior it started from (None: none), ``spread`` the
    instances' median absolute deviation of log size per dimension."""

    size: tuple[float, float, float]
    source: str
    instances: int = 0
    start: tuple[float, float, float] | None = None
    spread: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        # to 0.1 mm, as sizes.json holds it: a resumed run proposes with the very numbers the first one did
        self.size = tuple(round(float(v), 4) for v in self.size)

    def to_json(self) -> dict:
        out = {"size": [round(v, 4) for v in self.size], "source": self.source, "instances": self.instances}
        if self.start is not None:
            out["start"] = [round(v, 4) for v in self.start]
        if self.spread is not None:
            out["spread"] = [round(v, 4) for v in self.spread]
        return out

    @classmethod
    def from_json(cls, data: dict) -> ClassSize:
        start, spread = data.get("start"), data.get("spread")
        return cls(tuple(float(v) for v in data["size"]), str(data["source"]), int(data.get("instances", 0)),
                   None if start is None else tuple(float(v) for v in start),
                   None if spread is None else tuple(float(v) for v in spread))
