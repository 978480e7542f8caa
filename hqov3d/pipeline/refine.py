"""``hqov3d refine``: run the trained ACA denoiser over a ``propose`` output folder.

Writes the same layout as ``propose`` (``frames/``, ``results_nusc.json`` or ``kitti/``, ``summary.json``) with each
box refined, its confidence replaced by the fused score ``w * IoU_pred + (1 - w) * score_2d`` and its provenance
extended by ``box_before``, ``iou_pred`` and ``score_before``. Frames are resumable as in ``propose``. Proposals of
frames that are not in DATA are recorded as failed with the reason; frames without proposals stay empty.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import time
from pathlib import Path

import numpy as np

from hqov3d.data import DatasetSpec
from hqov3d.data.errors import DataError
from hqov3d.data.io import record_path, write_atomic
from hqov3d.pipeline.runner import mark_failed, remove_stale_temporaries, write_native_labels, write_outputs

log = logging.getLogger(__name__)


def _read_proposals(folder: Path) -> tuple[dict, dict[str, dict]]:
    summary_path = folder / "summary.json"
    if not summary_path.is_file():
        raise DataError("not a propose output folder (no summary.json)", folder)
    summary = json.loads(summary_path.read_text())
    records = {}
    for path in sorted((folder / "frames").glob("*.json")):
        rec = json.loads(path.read_text())
        records[rec["frame_id"]] = rec
    return summary, records


_STATE: dict = {}


def _state(spec: DatasetSpec, checkpoint: str, device: str, t_start, ddim_steps, iou_weight, gate=True,
           fuse_with="proposal") -> dict:
    """This process's refiner and dataset, built once per setting."""
    from hqov3d.denoiser.refine import Refiner

    weights = Path(checkpoint) / "model.safetensors"
    stamp = weights.stat().st_mtime_ns if weights.is_file() else None  # a checkpoint retrained in place
    key = json.dumps([dataclasses.asdict(spec), str(checkpoint), stamp, device, t_start, ddim_steps, iou_weight, gate,
                      fuse_with])
    if _STATE.get("key") != key:
        _STATE.clear()
        _STATE.update(key=key, refiner=Refiner(checkpoint, device, t_start, ddim_steps, iou_weight, gate,
                                                            fuse_with),
                      dataset=spec.open())
    return _STATE


def refine_frame_task(spec: DatasetSpec, settings: tuple, out: str, job: tuple[str, dict, dict]) -> dict:
    """Refine one frame (``job`` = frame id, its source record, the record's stub) and write its record; in any
    process (a Ray task)."""
    frame_id, source, rec = job
    st = _state(spec, *settings)
    try:
        rec.update(_refine_frame(st["dataset"], frame_id, source, st["refiner"], Path(out)))
    except Exception as exc:
        mark_failed(rec, frame_id, exc)
    write_atomic(record_path(Path(out), frame_id), json.dumps(rec))
    return rec


def run_refine(proposals: str | Path, spec: DatasetSpec, checkpoint: str | Path, out: str | Path,
               device: str = "cpu", t_start: int | None = None, ddim_steps: int | None = None,
               iou_weight: float | None = None, progress: bool = True, backend: str = "local",
               ray_address: str | None = None, workers: int = 1, gate: bool = True,
               fuse_with: str = "proposal") -> dict:
    """Refine every frame's proposals; returns the summary (also ``out/summary.json``).

    ``backend="ray"`` refines frames as Ray tasks (a local instance of ``workers`` CPUs when ``ray_address`` is
    None); the files written are the same.
    """
    from tqdm import tqdm

    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    proposals, out = Path(proposals), Path(out)
    src_summary, src = _read_proposals(proposals)
    if out.is_dir():
        remove_stale_temporaries(out)
    _STATE.clear()
    settings_args = (str(checkpoint), device, t_start, ddim_steps, iou_weight, gate, fuse_with)
    refiner = _state(spec, *settings_args)["refiner"]
    dataset = _STATE["dataset"]
    known = set(dataset.frame_ids())
    settings = {"checkpoint": refiner.meta["fingerprint"], "t_start": refiner.t_start, "steps": refiner.steps,
                "iou_weight": refiner.iou_weight, "gate": refiner.gate,
                "fuse_with": refiner.fuse_with, "proposals": src_summary.get("fingerprint")}
    fp = hashlib.md5(json.dumps(settings, sort_keys=True).encode()).hexdigest()
    frame_ids = [f for f in src if src[f].get("status") == "ok"] + [f for f in src if src[f].get("status") != "ok"]
    records: dict[str, dict] = {}
    todo = []
    for f in frame_ids:
        try:
            done = json.loads(record_path(out, f).read_text())
            if done.get("fingerprint") == fp and done.get("status") == "ok":
                records[f] = done
                continue
        except (OSError, ValueError):
            pass
        todo.append(f)
    start = time.perf_counter()
    bar = tqdm(total=len(todo), desc="refine", unit="frame", disable=not progress)
    jobs = []
    for f in todo:
        rec = {"frame_id": f, "fingerprint": fp, "method": f"{src_summary.get('method', '?')}+aca", "status": "ok"}
        source = src[f]
        if source.get("status") == "ok" and f in known:
            jobs.append((f, source, rec))
            continue
        if source.get("status") != "ok":
            rec.update(status="failed", error=f"proposals of this frame failed: {source.get('error')}")
        else:
            rec.update(status="failed", error=f"frame {f} of the proposals is not in {spec.path}")
            log.warning("skipping frame %s: not in %s", f, spec.path)
        records[f] = rec
        write_atomic(record_path(out, f), json.dumps(rec))
        bar.update()
    if backend == "ray" and jobs:
        from hqov3d.pipeline.ray_backend import map_frames, resolved

        remote_settings = (str(Path(checkpoint).resolve()),) + settings_args[1:]
        for job, rec in map_frames(refine_frame_task, jobs, (resolved(spec), remote_settings, str(out.resolve())),
                                   address=ray_address, num_cpus=workers, frame_of=lambda job: job[0],
                                   num_gpus=1.0 if device.startswith("cuda") else 0.0):
            records[job[0]] = rec
            bar.update()
    else:
        for job in jobs:
            records[job[0]] = refine_frame_task(spec, settings_args, str(out), job)
            bar.update()
    bar.close()
    boxes_done = sum(len(records[j[0]].get("proposals", [])) for j in jobs if records[j[0]]["status"] == "ok")
    wall = time.perf_counter() - start
    summary = write_outputs(out, frame_ids, records, f"{src_summary.get('method', '?')}+aca")
    summary.update(dataset=dataclasses.asdict(spec), fingerprint=fp, settings=settings, processed=len(todo),
                   proposals_from=str(proposals.resolve()), wall_seconds=wall,
                   config={"classes": src_summary.get("config", {}).get("classes", [])},
                   boxes_per_second=boxes_done / wall if boxes_done and wall > 0 else None)
    write_atomic(out / "summary.json", json.dumps(summary, indent=1, default=str))
    return summary


def _refine_frame(dataset, frame_id: str, source: dict, refiner, out: Path) -> dict:
    t0 = time.perf_counter()
    frame = dataset.load_frame(frame_id)
    t1 = time.perf_counter()
    props = source.get("proposals", [])
    boxes = np.array([p["box"] for p in props]).reshape(-1, 7)
    names = [p["name"] for p in props]
    scores_2d = np.array([p["score"] if refiner.fuse_with == "proposal" else p["provenance"].get("score_2d", p["score"])
                          for p in props])
    refined, iou, fused, changed = refiner.refine(frame, boxes, names, scores_2d)
    t2 = time.perf_counter()
    new = []
    for p, b, q, s, c in zip(props, refined, iou, fused, changed):
        prov = {**p["provenance"], "box_before": p["box"], "score_before": p["score"], "iou_pred": round(float(q), 5),
                "refined": bool(c)}
        new.append({"box": [round(float(v), 5) for v in b], "name": p["name"], "score": round(float(s), 6),
                    "provenance": prov})
    write_native_labels(out, frame, refined, names, fused)
    return {"dataset": frame.dataset, "detections": source.get("detections", len(props)),
            "lidar2global": None if frame.lidar2global is None else frame.lidar2global.tolist(),
            "proposals": new, "skipped": source.get("skipped", []),
            "timings_ms": {"load": (t1 - t0) * 1e3, "refine": (t2 - t1) * 1e3, "total": (t2 - t0) * 1e3}}
