"""Output folders that never lose, mix or overwrite data.

* No command writes over or inside any of its inputs (data folder, info file, proposals folder, checkpoint...), nor
  into a folder that holds one: :func:`check_apart` refuses before any work.
* Every output folder carries ``manifest.json``: the command, its configuration fingerprint, its inputs and the
  frames it covers. A later run into the folder resumes it only with the same command and fingerprint, and only if
  it covers at least the frames already there (so every record in the folder belongs to the outputs written beside
  it). Anything else is refused unless ``overwrite``, which deletes only the files the tool writes there.
* A folder that is not empty and holds no manifest is not the tool's: refused, even with ``overwrite``.
* ``overwrite`` replaces a run of the same command only: another command's run (its own file layout) is refused,
  so no folder ever mixes two commands' files.
* A run holds its folder locked from :meth:`RunFolder.claim` to :meth:`RunFolder.write_summary`
  (:class:`~hqov3d.files.FolderLock`): a second run started into it meanwhile is refused; a killed run's lock dies
  with it. A claim removes the temporaries a killed run left in the folders the command writes.
"""
from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

from hqov3d.data.io import read_json
from hqov3d.data.records import FrameRecord
from hqov3d.data.run_summary import RunSummary
from hqov3d.errors import DataError
from hqov3d.files import LOCK_NAME, TEMP_PREFIX, FolderBusy, FolderLock, remove_temporaries, write_atomic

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
    data = read_json(path, MANIFEST)
    if not isinstance(data, dict) or data.get("tool", "hqov3d") != "hqov3d" \
            or not {"command", "fingerprint"} <= set(data):
        raise DataError(f"--out holds a {MANIFEST} hqov3d did not write; choose a new or empty folder", path)
    try:
        return Manifest(**data)
    except TypeError as exc:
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


def own_folders(out: Path, patterns: tuple[str, ...] = RUN_FILES) -> list[Path]:
    """``out`` and the folders the tool writes there by ``patterns`` (not a nested run's folders)."""
    dirs = {str(Path(pattern).parent) for pattern in patterns} - {"."}
    return [out, *sorted({p for d in dirs for p in out.glob(d) if p.is_dir()})]


def remove_own_temporaries(out: Path, patterns: tuple[str, ...] = RUN_FILES) -> int:
    """Delete the temporaries of the tool's atomic writes that a killed run left in :func:`own_folders`."""
    stale = sum(remove_temporaries(folder, recursive=False) for folder in own_folders(out, patterns))
    if stale:
        log.info("removed %d temporary files of an interrupted run in %s", stale, out)
    return stale


def clear_own_files(out: Path, patterns: tuple[str, ...] = RUN_FILES) -> int:
    """Delete the files the tool writes in ``out`` (``patterns``) and its temporaries; nothing else."""
    removed = remove_own_temporaries(out, patterns)
    for pattern in patterns:
        for path in out.glob(pattern):
            if path.is_file():
                path.unlink()
                removed += 1
    tops = {pattern.split("/")[0] for pattern in patterns if "/" in pattern}
    for folder in sorted((p for top in tops for p in [out / top, *(out / top).rglob("*")] if p.is_dir()),
                         key=lambda p: -len(p.parts)):
        if not any(folder.iterdir()):
            folder.rmdir()  # a folder the tool made, now empty
    return removed


def _is_ours(path: Path) -> bool:
    """The lock file, or a temporary of an atomic write (all a run killed before its manifest leaves)."""
    return path.name == LOCK_NAME or (path.name.startswith(TEMP_PREFIX) and path.name.endswith(".tmp"))


def previous_run(out: Path) -> Manifest | None:
    """The manifest of the run in ``out`` (None: no folder, or an empty one).

    Raises:
        DataError: ``out`` is not empty and not the tool's, or its manifest is unreadable.
    """
    if not out.is_dir() or all(_is_ours(p) for p in out.iterdir()):
        return None
    old = _read(out) or _legacy(out)
    if old is None:
        raise DataError(f"--out is not empty and was not written by hqov3d (no {MANIFEST}); choose a new or "
                        "empty folder", out)
    return old


def refuse_other_command(out: Path, old: Manifest, command: str, patterns: tuple[str, ...] = RUN_FILES) -> None:
    """Refuse ``out``'s run ``old`` to ``command`` (writing ``patterns``) unless it is ``command``'s own: neither
    resumed nor replaced, even with ``--overwrite`` (its files are not this command's to delete).

    Raises:
        DataError: ``old`` is another command's run, naming it.
    """
    frame_run = set(RUN_FILES) <= set(patterns)  # a run of an earlier version ("?") is a frame run
    if old.command != command and not (old.command == "?" and frame_run):
        what = f"a {old.command} run" if old.command != "?" else "a frame run of an earlier hqov3d version"
        raise DataError(f"--out holds {what}, and {command} neither resumes nor replaces another command's run; "
                        "choose another --out", out)


def prepare_output(out: str | Path, manifest: Manifest, overwrite: bool = False,
                   patterns: tuple[str, ...] = RUN_FILES) -> bool:
    """Make ``out`` ready for ``manifest``'s run; returns whether it resumes a previous one. The caller holds the
    folder (:meth:`RunFolder.claim` locks it first).

    Raises:
        DataError: ``out`` belongs to another run (without ``overwrite``), another command's run (even with it), or
            is not the tool's.
    """
    out = Path(out)
    old = previous_run(out)
    resumed = False
    if old is not None:
        refuse_other_command(out, old, manifest.command, patterns)
        same = old.fingerprint == manifest.fingerprint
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
        else:
            resumed = True
    if out.is_dir():
        remove_own_temporaries(out, patterns)  # a killed run's (a resumed or never-begun one's)
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / MANIFEST, json.dumps(asdict(manifest), indent=1))
    return resumed


class RunFolder:
    """The output of one command, guarded the same way for every command that writes one.

    Built before any work, it refuses an output that is or holds one of the command's ``inputs``
    (:func:`check_apart`); :meth:`claim` then locks the folder and makes it this run's (its manifest: resume the
    same run, refuse another, ``overwrite`` deletes only the files in ``files``), and :meth:`write_summary` writes
    the run's summary last and lets the folder go. ``folder=False``: the output is one file (an info export),
    whose summary goes beside it as ``<out>.summary.json``.
    """

    def __init__(self, out: str | Path, command: str, inputs: dict[str, str | Path | None],
                 files: tuple[str, ...] = RUN_FILES, folder: bool = True) -> None:
        check_apart(out, inputs, command, folder=folder)
        self.out, self.command, self.files, self.folder = Path(out), command, files, folder
        self.inputs = {k: str(v) for k, v in inputs.items() if v}
        self._lock: FolderLock | None = None

    def claim(self, fingerprint: str, frames: list[str] | tuple[str, ...] = (), overwrite: bool = False) -> bool:
        """Lock the folder and make it this run's (see :func:`prepare_output`); returns whether it resumes an
        earlier run. The lock is held until :meth:`write_summary` (or :meth:`release`).

        Raises:
            DataError: another run holds the folder now, or :func:`prepare_output` refuses it.
        """
        if not self.folder:
            raise ValueError("a single-file output has no folder to claim")
        previous_run(self.out)  # a folder that is not the tool's gets no lock file either
        self.out.mkdir(parents=True, exist_ok=True)
        try:
            self._lock = FolderLock(self.out)
        except FolderBusy as busy:
            raise DataError(f"--out is in use by another hqov3d run ({busy.holder or 'another process'}); wait "
                            "for it to end or choose another --out", self.out) from None
        try:
            return prepare_output(self.out, Manifest(self.command, fingerprint, self.inputs, list(frames)),
                                  overwrite, self.files)
        except BaseException:
            self.release()
            raise

    def release(self) -> None:
        """Let other runs into the folder (idempotent; a process that ends releases it anyway)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    @property
    def summary_path(self) -> Path:
        return self.out / "summary.json" if self.folder else self.out.with_name(self.out.name + ".summary.json")

    def write_summary(self, summary) -> Path:
        """Write ``summary`` (anything with ``to_json()``, or a dict) atomically; returns its path."""
        data = summary.to_json() if hasattr(summary, "to_json") else summary
        write_atomic(self.summary_path, json.dumps(data, indent=1, default=str))
        self.release()  # the summary comes last: the run is done
        return self.summary_path
