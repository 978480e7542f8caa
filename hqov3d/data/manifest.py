"""Output folders that never lose, mix or overwrite data.

* No command writes over or inside any of its inputs (data folder, info file, proposals folder, checkpoint...), nor
  into a folder that holds one: :func:`check_apart` refuses before any work.
* Every output folder carries ``manifest.json``: the command, its configuration fingerprint, its inputs and the
  frames it covers. A later run into the folder resumes it only with the same command and fingerprint, and only if
  it covers at least the frames already there (so every record in the folder belongs to the outputs written beside
  it). Anything else is refused unless ``overwrite``, which deletes only the files the tool writes there.
* A folder that is not empty and holds no manifest is not the tool's: refused, even with ``overwrite``.
"""
from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

from hqov3d.data.records import FrameRecord
from hqov3d.data.run_summary import RunSummary
from hqov3d.errors import DataError
from hqov3d.files import remove_temporaries, write_atomic

log = logging.getLogger(__name__)
MANIFEST = "manifest.json"
#: What a frame run writes in its folder (the only files ``overwrite`` deletes there).
RUN_FILES = ("frames/*.json", "kitti/*.txt", "argoverse/*/per_sweep_annotations_amodal/tracked_object_labels_*.json",
             "results_nusc.json", "summary.json", "sizes.json", MANIFEST)


@dataclass
class Manifest:
    """Who wrote an output folder, with what."""

    command: str
    fingerprint: str
    inputs: dict[str, str] = field(default_factory=dict)  # what -> path; inputs not given (None) are left out
    frames: list[str] = field(default_factory=list)
    tool: str = "hqov3d"

    def __post_init__(self) -> None:
        self.inputs = {k: str(v) for k, v in self.inputs.items() if v}


def check_apart(out: str | Path, inputs: dict[str, str | Path | None], command: str, folder: bool = True) -> None:
    """Refuse an output that is one of the inputs, lies inside one, or holds one (``inputs``: what -> path); a
    ``folder`` output must not be a file.

    Raises:
        DataError: naming both paths.
    """
    target = Path(out).expanduser().resolve()
    for what, path in inputs.items():
        if path is None:
            continue
        source = Path(path).expanduser().resolve()
        if target == source or source in target.parents:
            raise DataError(f"{command} would write over or inside its input {what} ({source}); choose an --out "
                            "outside it", out)
        if target in source.parents:
            raise DataError(f"{command} --out holds its input {what} ({source}); choose an --out that does not "
                            "contain the inputs", out)
    if folder and target.exists() and not target.is_dir():
        raise DataError(f"{command} --out must be a folder, and this is a file", out)


def _read(out: Path) -> Manifest | None:
    path = out / MANIFEST
    if not path.is_file():
        return None
    try:
        return Manifest(**json.loads(path.read_text()))
    except (OSError, ValueError, TypeError) as exc:
        raise DataError(f"unreadable {MANIFEST} ({exc}); not resuming into this folder", path) from exc


def _legacy(out: Path) -> Manifest | None:
    """A run folder of an earlier version (``summary.json`` + ``frames/``, no manifest)."""
    try:
        summary = RunSummary.from_json(json.loads((out / "summary.json").read_text()))
    except (OSError, ValueError, RecursionError):
        return None
    if not (out / "frames").is_dir():
        return None
    frames = []
    for path in (out / "frames").glob("*.json"):
        try:
            frames.append(FrameRecord.from_json(json.loads(path.read_text())).frame_id)
        except (OSError, ValueError, KeyError, TypeError, RecursionError):
            frames.append(path.stem)
    return Manifest("?", summary.fingerprint, frames=sorted(frames))


def clear_own_files(out: Path, patterns: tuple[str, ...] = RUN_FILES) -> int:
    """Delete the files the tool writes in ``out`` (``patterns``) and its temporaries; nothing else."""
    removed = 0
    for pattern in patterns:
        for path in out.glob(pattern):
            if path.is_file():
                path.unlink()
                removed += 1
    removed += remove_temporaries(out)
    tops = {pattern.split("/")[0] for pattern in patterns if "/" in pattern}
    for folder in sorted((p for top in tops for p in [out / top, *(out / top).rglob("*")] if p.is_dir()),
                         key=lambda p: -len(p.parts)):
        if not any(folder.iterdir()):
            folder.rmdir()  # a folder the tool made, now empty
    return removed


def prepare_output(out: str | Path, manifest: Manifest, overwrite: bool = False,
                   patterns: tuple[str, ...] = RUN_FILES) -> bool:
    """Make ``out`` ready for ``manifest``'s run; returns whether it resumes a previous one.

    Raises:
        DataError: ``out`` belongs to another run (without ``overwrite``), or is not the tool's.
    """
    out = Path(out)
    if out.is_dir() and any(out.iterdir()):
        old = _read(out) or _legacy(out)
        if old is None:
            raise DataError(f"--out is not empty and was not written by hqov3d (no {MANIFEST}); choose a new or "
                            "empty folder", out)
        same = old.command in (manifest.command, "?") and old.fingerprint == manifest.fingerprint
        covered = set(old.frames) <= set(manifest.frames)
        if not (same and covered):
            who = f"a {old.command} run" if old.command != "?" else "a run of an earlier hqov3d version or"
            why = (f"{who} of another configuration (fingerprint {old.fingerprint[:8]}, this run's "
                   f"{manifest.fingerprint[:8]})" if not same else
                   f"{len(set(old.frames) - set(manifest.frames))} frames this run does not cover (a --limit or "
                   "--split of fewer frames)")
            if not overwrite:
                raise DataError(f"--out holds {why}; resume with the same settings, choose another --out, or pass "
                                "--overwrite to replace that run's files", out)
            log.warning("--overwrite: deleting %d files of the previous run in %s", clear_own_files(out, patterns),
                        out)
            resumed = False
        else:
            resumed = True
    else:
        resumed = False
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / MANIFEST, json.dumps(asdict(manifest), indent=1))
    return resumed


class RunFolder:
    """The output of one command, guarded the same way for every command that writes one.

    Built before any work, it refuses an output that is or holds one of the command's ``inputs``
    (:func:`check_apart`); :meth:`claim` then makes the folder this run's (its manifest: resume the same run,
    refuse another, ``overwrite`` deletes only the files in ``files``), and :meth:`write_summary` writes the run's
    summary last. ``folder=False``: the output is one file (an info export), whose summary goes beside it as
    ``<out>.summary.json``.
    """

    def __init__(self, out: str | Path, command: str, inputs: dict[str, str | Path | None],
                 files: tuple[str, ...] = RUN_FILES, folder: bool = True) -> None:
        check_apart(out, inputs, command, folder=folder)
        self.out, self.command, self.files, self.folder = Path(out), command, files, folder
        self.inputs = {k: str(v) for k, v in inputs.items() if v}

    def claim(self, fingerprint: str, frames: list[str] | tuple[str, ...] = (), overwrite: bool = False) -> bool:
        """Make the folder this run's (see :func:`prepare_output`); returns whether it resumes an earlier one."""
        if not self.folder:
            raise ValueError("a single-file output has no folder to claim")
        return prepare_output(self.out, Manifest(self.command, fingerprint, self.inputs, list(frames)), overwrite,
                              self.files)

    @property
    def summary_path(self) -> Path:
        return self.out / "summary.json" if self.folder else self.out.with_name(self.out.name + ".summary.json")

    def write_summary(self, summary) -> Path:
        """Write ``summary`` (anything with ``to_json()``, or a dict) atomically; returns its path."""
        data = summary.to_json() if hasattr(summary, "to_json") else summary
        write_atomic(self.summary_path, json.dumps(data, indent=1, default=str))
        return self.summary_path
