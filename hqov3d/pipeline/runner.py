"""Running ``propose`` over a dataset: worker processes, progress, resumption, outputs.

Output layout (``OUT``)::

    frames/<frame id>.json   one record per frame: proposals with provenance, skipped detections and why,
                             per-stage timings; written atomically, so a killed run leaves no partial file
    results_nusc.json        nuScenes detection results (global frame, wlh, quaternion) for nuScenes-like data,
                             with every frame's sample token present
    kitti/<frame id>.txt     KITTI label_2 files with a score column, for KITTI (object and tracking) data
    argoverse/<log>/per_sweep_annotations_amodal/tracked_object_labels_<ns>.json
                             Argoverse 1 label records with a score, for Argoverse data
    summary.json             config, counts, mean stage timings, failed frames

A frame whose record exists with the same configuration fingerprint is not processed again; a frame that failed
(bad input) is retried on the next run. One frame's failure is logged and recorded; the run goes on.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import multiprocessing
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from hqov3d.classes import resolve_classes
from hqov3d.data import DatasetSpec
from hqov3d.data.errors import DataError
from hqov3d.data.io import record_path, write_atomic
from hqov3d.data.writers import (
    argoverse_label_records, kitti_label_lines, nuscenes_result_boxes, write_nuscenes_results,
)
from hqov3d.pipeline.propose import ProposeConfig, propose_frame
from hqov3d.seeker import detections_for_frame, make_mask_source, make_seeker

log = logging.getLogger(__name__)
_STATE: dict = {}


def fingerprint(spec: DatasetSpec, cfg: ProposeConfig) -> str:
    blob = json.dumps({"spec": dataclasses.asdict(spec), "cfg": dataclasses.asdict(cfg)}, sort_keys=True, default=str)
    return hashlib.md5(blob.encode()).hexdigest()


def _init(spec: DatasetSpec, cfg: ProposeConfig, out: str, fp: str | None = None) -> None:
    """Open the dataset and build the seeker once per process (``fp``: the run's fingerprint, if not this spec's)."""
    key = (fp or fingerprint(spec, cfg), str(out))
    if _STATE.get("key") == key:
        return
    dataset = spec.open()
    cmap = resolve_classes(cfg.classes, dataset.vocabulary, f"{dataset.kind} data")
    # GT2D matches annotations by their native names; detectors and detection files by the classes' own names
    classes = cmap.label_to_class() if cfg.seeker.seeker == "gt2d" else {c: c for c in cmap.classes}
    _STATE.update(key=key, dataset=dataset, cfg=cfg, out=Path(out), fp=key[0],
                  seeker=make_seeker(cfg.seeker, dataset.root), masks=make_mask_source(cfg.seeker, dataset.root),
                  classes=classes)


def _init_worker(spec: DatasetSpec, cfg: ProposeConfig, out: str) -> None:
    """A pool worker: one BLAS/OpenMP thread, since N spinning thread pools on N cores slow every worker down
    several times over (measured: 2 workers on 2 cores took 2.4x longer than 1 without this)."""
    from threadpoolctl import threadpool_limits

    _STATE["threads"] = threadpool_limits(limits=1)
    _init(spec, cfg, out)


def process_frame_task(spec: DatasetSpec, cfg: ProposeConfig, out: str, fp: str, frame_id: str) -> dict:
    """One frame in any process (a Ray task): set up this process's state if needed, process, return the record."""
    _init(spec, cfg, out, fp)
    return _process(frame_id)


def _proposal_json(p) -> dict:
    return {"box": [round(float(v), 5) for v in p.box], "name": p.name, "score": round(float(p.score), 6),
            "provenance": {k: (round(v, 5) if isinstance(v, float) else v) for k, v in p.provenance.items()}}


def _process(frame_id: str) -> dict:
    """Process one frame in this process and write its record; returns the record."""
    st = _STATE
    cfg: ProposeConfig = st["cfg"]
    start = time.perf_counter()
    rec = {"frame_id": frame_id, "fingerprint": st["fp"], "method": cfg.method, "status": "ok"}
    try:
        frame = st["dataset"].load_frame(frame_id)
        if not frame.cameras:
            missing = ", ".join(str(p) for p in frame.meta.get("missing_images", [])) or "no camera in the data"
            raise DataError(f"the frame has no camera image ({missing}); propose finds objects in images",
                            frame.source or None, frame_id)
        t_load = time.perf_counter()
        dets = detections_for_frame(st["seeker"], st["masks"], frame, st["classes"])
        t_seek = time.perf_counter()
        result = propose_frame(frame, dets, cfg)
        timings = {"load": (t_load - start) * 1e3, "seeker": (t_seek - t_load) * 1e3, **result["timings_ms"]}
        timings["total"] = (time.perf_counter() - start) * 1e3
        rec.update(
            dataset=frame.dataset, detections=result["detections"],
            lidar2global=None if frame.lidar2global is None else frame.lidar2global.tolist(),
            proposals=[_proposal_json(p) for p in result["proposals"]], skipped=result["skipped"],
            timings_ms={k: round(v, 3) for k, v in timings.items()})
        props = result["proposals"]
        write_native_labels(st["out"], frame, np.array([p.box for p in props]), [p.name for p in props],
                            np.array([p.score for p in props]))
    except Exception as exc:
        mark_failed(rec, frame_id, exc)
    write_atomic(record_path(st["out"], frame_id), json.dumps(rec))
    return rec


def mark_failed(rec: dict, frame_id: str, exc: Exception) -> None:
    """Record a frame's failure: bad input (DataError) as a logged skip, anything else (a bug) with its traceback;
    either way the run goes on and the next run retries the frame."""
    if isinstance(exc, DataError):
        log.warning("skipping frame %s: %s", frame_id, exc)
        rec.update(status="failed", error=str(exc))
    else:
        log.error("frame %s failed: %s", frame_id, exc)
        rec.update(status="failed", error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())


def write_native_labels(out: Path, frame, boxes: np.ndarray, names: list[str], scores: np.ndarray) -> None:
    """A frame's (N, 7) boxes in its dataset's own label layout too, where it has one: KITTI (object, tracking)
    label files, Argoverse per-sweep records."""
    if "rect_from_lidar" in frame.meta:
        write_kitti(out, frame, boxes, names, scores)
    if frame.dataset == "argoverse":
        write_argoverse(out, frame, boxes, names, scores)


def write_kitti(out: Path, frame, boxes: np.ndarray, names: list[str], scores: np.ndarray) -> None:
    """KITTI label file of one frame's boxes (LiDAR frame) with scores."""
    cam = next(iter(frame.cameras.values()))
    boxes = np.asarray(boxes).reshape(-1, 7)
    boxes2d = cam.project_boxes(boxes)[0] if len(boxes) else np.zeros((0, 4))
    lines = kitti_label_lines(boxes, names, np.asarray(scores), frame.meta["rect_from_lidar"], boxes2d)
    write_atomic(out / "kitti" / f"{frame.frame_id}.txt", "".join(line + "\n" for line in lines))


def write_argoverse(out: Path, frame, boxes: np.ndarray, names: list[str], scores: np.ndarray) -> None:
    """An Argoverse sweep's boxes in the log's own layout:
    ``argoverse/<log>/per_sweep_annotations_amodal/tracked_object_labels_<ns>.json``."""
    recs = argoverse_label_records(np.asarray(boxes).reshape(-1, 7), list(names), np.asarray(scores),
                                   int(frame.frame_id))
    folder = out / "argoverse" / str(frame.meta.get("log_id", "log")) / "per_sweep_annotations_amodal"
    write_atomic(folder / f"tracked_object_labels_{frame.frame_id}.json", json.dumps(recs))


def remove_stale_temporaries(out: Path) -> int:
    """Delete the temporary files of atomic writes that a killed run left behind (one writer per folder)."""
    stale = [p for sub in ("frames", "kitti", "argoverse/*/per_sweep_annotations_amodal")
             for p in out.glob(f"{sub}/.*.tmp")] + list(out.glob(".*.tmp"))
    for path in stale:
        path.unlink(missing_ok=True)
    if stale:
        log.info("removed %d temporary files of an interrupted run in %s", len(stale), out)
    return len(stale)


def _done(out: Path, frame_id: str, fp: str) -> dict | None:
    path = record_path(out, frame_id)
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return rec if rec.get("fingerprint") == fp and rec.get("status") == "ok" else None


BACKENDS = ("local", "ray")


def run_propose(spec: DatasetSpec, cfg: ProposeConfig, out: str | Path, workers: int = 1,
                limit: int | None = None, progress: bool = True, backend: str = "local",
                ray_address: str | None = None) -> dict:
    """Propose boxes for every frame (or the first ``limit``) of a dataset; see the module docstring.

    ``backend="local"`` runs ``workers`` processes on this machine; ``"ray"`` runs frames as Ray tasks on the
    cluster at ``ray_address`` (a local Ray instance of ``workers`` CPUs when None), see
    :mod:`hqov3d.pipeline.ray_backend`. Both write the same files.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    from tqdm import tqdm

    out = Path(out)
    dataset = spec.open()
    cmap = resolve_classes(cfg.classes, dataset.vocabulary, f"{dataset.kind} data at {spec.path}")
    out.mkdir(parents=True, exist_ok=True)  # only once the input and the classes are known to be good
    remove_stale_temporaries(out)
    # the run's config carries every class's effective prior (the dataset's own where it has one)
    cfg = dataclasses.replace(cfg, priors={**cfg.priors, **{c: tuple(float(v) for v in cfg.prior(c, cmap.members[c]))
                                                             for c in cmap.classes}})
    frame_ids = dataset.frame_ids()[:limit] if limit else dataset.frame_ids()
    fp = fingerprint(spec, cfg)
    if cfg.seeker.seeker == "file" and cfg.seeker.detections:
        from hqov3d.seeker.detections_file import load_detections

        unknown = set(load_detections(Path(cfg.seeker.detections), skip_invalid=True)) - set(dataset.frame_ids())
        if unknown:
            log.warning("%s: %d frames of the detections file are not in %s (e.g. %s)", cfg.seeker.detections,
                        len(unknown), spec.path, sorted(unknown)[:3])
    records = {f: r for f in frame_ids if (r := _done(out, f, fp)) is not None}
    todo = [f for f in frame_ids if f not in records]
    if records:
        log.info("resuming: %d of %d frames already done", len(records), len(frame_ids))
    start = time.perf_counter()
    bar = tqdm(total=len(todo), desc=f"propose ({cfg.method})", unit="frame", disable=not progress)
    if backend == "ray" and todo:
        from hqov3d.pipeline.ray_backend import map_frames, resolved

        on_gpu = cfg.seeker.device.startswith("cuda") and (cfg.seeker.seeker in ("grounding-dino", "owlv2")
                                                            or cfg.seeker.masks == "sam")
        gpus = 1.0 if on_gpu else 0.0
        for fid, rec in map_frames(process_frame_task, todo, (resolved(spec), cfg, str(out.resolve()), fp),
                                   address=ray_address, num_cpus=workers, num_gpus=gpus):
            records[fid] = rec
            bar.update()
    elif workers > 1 and len(todo) > 1:
        # spawn, not fork: the parent may hold OpenMP/BLAS thread pools (DBSCAN, torch) that a forked child
        # would inherit locked
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker,
                                 initargs=(spec, cfg, str(out))) as pool:
            futures = {pool.submit(_process, f): f for f in todo}
            for fut in as_completed(futures):
                records[futures[fut]] = fut.result()
                bar.update()
    else:
        _STATE.clear()  # a fresh dataset object for every local run
        _init(spec, cfg, str(out))
        for f in todo:
            records[f] = _process(f)
            bar.update()
    bar.close()
    wall = time.perf_counter() - start
    summary = write_outputs(out, frame_ids, records, cfg.method)
    summary.update(classes={c: list(cmap.members[c]) for c in cmap.classes}, missing_frames=dataset.missing_frames(),
                   dataset=dataclasses.asdict(spec), fingerprint=fp, processed=len(todo), wall_seconds=wall,
                   workers=workers, backend=backend, frames_per_second=len(todo) / wall if todo and wall > 0 else None,
                   config=dataclasses.asdict(cfg))
    write_atomic(out / "summary.json", json.dumps(summary, indent=1, default=str))
    return summary


def write_outputs(out: Path, frame_ids: list[str], records: dict[str, dict], method: str) -> dict:
    """nuScenes results (when every frame has a global pose) and the counts/timings part of ``summary.json``."""
    ok = [records[f] for f in frame_ids if records[f]["status"] == "ok"]
    failed = {f: records[f]["error"] for f in frame_ids if records[f]["status"] != "ok"}
    if all(r.get("lidar2global") is not None for r in ok) and ok:
        results = {}
        for f in frame_ids:
            r = records[f]
            props = r.get("proposals", [])
            results[f] = nuscenes_result_boxes(
                f, np.array([p["box"] for p in props]).reshape(-1, 7), [p["name"] for p in props],
                np.array([p["score"] for p in props]), np.array(r["lidar2global"])) if props else []
        write_nuscenes_results(out / "results_nusc.json", results, {"hqov3d_method": method})
    skipped: dict[str, int] = {}
    for r in ok:
        for s in r.get("skipped", []):
            skipped[s["reason"]] = skipped.get(s["reason"], 0) + 1
    stages = sorted({k for r in ok for k in r["timings_ms"]})
    timing = {k: float(np.mean([r["timings_ms"].get(k, 0.0) for r in ok])) for k in stages} if ok else {}
    if failed:
        log.warning("%d of %d frames failed (see %s): %s", len(failed), len(frame_ids), out / "summary.json",
                    next(iter(failed.values())))
    return {"method": method, "frames": len(frame_ids), "failed": failed,
            "detections": int(sum(r.get("detections", 0) for r in ok)),
            "proposals": int(sum(len(r["proposals"]) for r in ok)), "skipped_detections": skipped,
            "mean_ms_per_frame": timing}
