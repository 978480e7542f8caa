"""``OUT/summary.json`` of a frame run (``propose``, ``refine``, ``track``): what ran, on what, with which settings, and
what came of it. Every reader goes through :class:`RunSummary`; nothing else knows the file's keys.

The configuration is kept as each command's config dataclass wrote it (:func:`dataclasses.asdict`): ``config`` the
command's own, ``propose_config`` that of the ``propose`` run the boxes come from (for ``propose`` the same; ``refine``
and ``track`` carry their source's forward, so the selector, ground and priors of any run are one read away);
:func:`hqov3d.config.build` turns either back into its dataclass.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from hqov3d.data.class_size import ClassSize
from hqov3d.data.io import read_json
from hqov3d.errors import DataError
from hqov3d.files import write_atomic

SUMMARY = "summary.json"
COMMANDS = ("propose", "refine", "track")


@dataclass
class RunSummary:
    """A frame run's summary.

    Attributes:
        command: ``propose``, ``refine`` or ``track``; method: what made the boxes (``imcv``, ``imcv+aca``...).
        fingerprint: the configuration's fingerprint (every record carries it).
        classes: the classes as the user typed them; class_members: each class's native names in the data.
        dataset: the :class:`~hqov3d.data.DatasetSpec` fields; config / propose_config: see the module docstring.
        proposals_from: the run folder a refine / track run read.
        settings: what the fingerprint covers beyond the config (a checkpoint's digest, the source's fingerprint).
        frames, failed, detections, proposals, skipped_detections: counts (failed: frame id -> reason).
        mean_ms_per_frame: mean stage timings of the ok frames; wall_seconds, processed (frames run now),
            workers, backend, frames_per_second: this invocation's.
        missing_frames: frames the dataset lists without data (propose).
        boxes_per_second: refine; sequences, tracks, tracked_now (frames): track.
        class_sizes: class -> the :class:`~hqov3d.data.class_size.ClassSize` the run used (its size, source,
            instances and start); sizing_seconds: the measurement pass's time (:mod:`hqov3d.pipeline.sizes`).
        results_left_out: classes without a nuScenes detection name, whose boxes ``results_nusc.json`` cannot hold
            (they are in the records and the dataset's own label files); label_names: class -> the one-word type
            the KITTI label files give it (``trash can`` -> ``trash_can``).
    """

    command: str
    method: str
    fingerprint: str
    classes: list[str] = field(default_factory=list)
    class_members: dict[str, list[str]] = field(default_factory=dict)
    dataset: dict[str, Any] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    propose_config: dict[str, Any] = field(default_factory=dict)
    proposals_from: str | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    frames: int = 0
    failed: dict[str, str] = field(default_factory=dict)
    detections: int = 0
    proposals: int = 0
    skipped_detections: dict[str, int] = field(default_factory=dict)
    mean_ms_per_frame: dict[str, float] = field(default_factory=dict)
    wall_seconds: float = 0.0
    processed: int = 0
    workers: int = 1
    backend: str = "local"
    frames_per_second: float | None = None
    missing_frames: dict[str, str] = field(default_factory=dict)
    boxes_per_second: float | None = None
    sequences: int | None = None
    tracks: int | None = None
    tracked_now: int | None = None
    class_sizes: dict[str, ClassSize] = field(default_factory=dict)
    sizing_seconds: float = 0.0
    results_left_out: list[str] = field(default_factory=list)
    label_names: dict[str, str] = field(default_factory=dict)

    @property
    def ok_frames(self) -> int:
        return self.frames - len(self.failed)

    def to_json(self) -> dict[str, Any]:
        return {"schema": "hqov3d-run-summary", **asdict(self),
                "class_sizes": {c: s.to_json() for c, s in self.class_sizes.items()}}

    @classmethod
    def from_json(cls, data: dict[str, Any], source: str | Path = SUMMARY) -> RunSummary:
        """A summary of this version, or of an earlier one (no ``command``; ``classes`` as class -> members; a
        track run's propose settings in its ``config``).

        Raises:
            DataError: not a run summary.
        """
        if not isinstance(data, dict) or "method" not in data or "fingerprint" not in data:
            raise DataError("not a run summary (no method and fingerprint)", source)
        if data.get("schema") == "hqov3d-run-summary":
            known = {k: v for k, v in data.items() if k in cls.__dataclass_fields__}
            try:
                known["class_sizes"] = {str(c): ClassSize.from_json(v)
                                        for c, v in (known.get("class_sizes") or {}).items()}
                return cls(**known)
            except (TypeError, KeyError, ValueError, AttributeError) as exc:
                raise DataError(f"not a run summary ({exc})", source) from None
        return cls._legacy(data)

    @classmethod
    def _legacy(cls, data: dict[str, Any]) -> RunSummary:
        config = data.get("config") or {}
        raw_classes = data.get("classes") or config.get("classes") or []
        members = {str(c): list(m) for c, m in raw_classes.items()} if isinstance(raw_classes, dict) else {}
        command = "refine" if "refine" in config else "track" if "track" in config else "propose"
        # a refine run kept none of its source's settings: read_run_summary follows proposals_from for them
        propose = config if command == "propose" else {} if command == "refine" else {
            k: config[k] for k in ("classes", "priors", "selector", "ground") if k in config}
        return cls(command=command, method=str(data["method"]), fingerprint=str(data["fingerprint"]),
                   classes=[str(c) for c in raw_classes], class_members=members, dataset=data.get("dataset") or {},
                   config=config, propose_config=propose, proposals_from=data.get("proposals_from"),
                   settings=data.get("settings") or {}, frames=int(data.get("frames", 0)),
                   failed=dict(data.get("failed") or {}), detections=int(data.get("detections", 0)),
                   proposals=int(data.get("proposals", 0)),
                   skipped_detections=dict(data.get("skipped_detections") or {}),
                   mean_ms_per_frame=dict(data.get("mean_ms_per_frame") or {}))

    def write(self, out: str | Path) -> Path:
        """Write ``out/summary.json`` atomically; returns its path."""
        path = Path(out) / SUMMARY
        write_atomic(path, json.dumps(self.to_json(), indent=1, default=str))
        return path


def read_run_summary(out: str | Path, what: str = "a propose/refine/track output folder") -> RunSummary:
    """The summary of run folder ``out``; a refine run of an earlier version without its source's propose settings
    gets them from the run it refined, where that still exists.

    Raises:
        DataError: ``out`` holds no summary (it is not a run folder), or an unreadable one.
    """
    path = Path(out) / SUMMARY
    if not path.is_file():
        raise DataError(f"not {what} (no {SUMMARY})", out)
    summary = RunSummary.from_json(read_json(path, "run summary"), path)
    if not summary.propose_config and summary.proposals_from and Path(summary.proposals_from).is_dir():
        summary.propose_config = read_run_summary(summary.proposals_from).propose_config
    return summary
