"""``hqov3d propose``: per frame, seeker -> ground removal -> localizer + selector lattice per detection, then one
continuous fit for all of the frame's detections (IMCV), or Find n' Propagate (:mod:`hqov3d.baseline`) -> one box per
object across cameras (IMCV, ``baseline-ray``; the official Find n' keeps one per 2D box) -> proposals with provenance
and a calibrated confidence. This module only wires the components together;
:mod:`hqov3d.pipeline.runner` runs it over a dataset and :mod:`hqov3d.pipeline.outputs` says what it writes."""
from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hqov3d.baseline import BaselineConfig
from hqov3d.classes import NOVEL_CLASSES, checked_priors, resolve_classes, size_prior
from hqov3d.config import fingerprint
from hqov3d.data import DatasetSpec
from hqov3d.data.frame import Frame
from hqov3d.data.manifest import Manifest, check_apart, prepare_output
from hqov3d.data.records import FrameRecord
from hqov3d.errors import DataError
from hqov3d.files import write_atomic
from hqov3d.geometry.boxes import count_points_in_boxes
from hqov3d.localizer import GroundConfig, GroundModel, LocalizerConfig, size_limit
from hqov3d.pipeline.detections import (
    finish_imcv,
    imcv_detection,
    official_detection,
    official_inputs,
    ray_detection,
    timer,
)
from hqov3d.pipeline.outputs import write_outputs
from hqov3d.pipeline.runner import BACKENDS, FrameJob, run_frames
from hqov3d.seeker import (
    Detection2D,
    SeekerConfig,
    check_seeker_files,
    detections_for_frame,
    make_mask_source,
    make_seeker,
)
from hqov3d.selector import SelectorConfig, ViewProposal, best_of_groups, fuse_views
from hqov3d.selector.confidence import ConfidenceConfig, proposal_confidence

log = logging.getLogger(__name__)
METHODS = ("imcv", "baseline", "baseline-ray")


@dataclass
class ProposeConfig:
    """Everything ``hqov3d propose`` does (defaults: the paper's novel classes, GT2D boxes, box masks).

    Attributes:
        classes: classes to propose boxes for; each needs a size prior.
        method: ``imcv`` (HQ-OV3D's generator), ``baseline`` (the official Find n' Propagate box seeker) or
            ``baseline-ray`` (this project's earlier variant of it); see :mod:`hqov3d.baseline`.
        baseline: both baselines' settings (:class:`~hqov3d.baseline.BaselineConfig`).
        priors: class -> (l, w, h) in metres, overriding the built-in priors (the paper's Appendix table and the
            native classes' in :data:`hqov3d.classes.PRIORS`); a run fills in every class's effective prior.
        nms_iou: proposals of one class overlapping more than this in BEV are one object (seen by two cameras);
            ``imcv`` and ``baseline-ray`` only (the official Find n' merges nothing across cameras).
        confidence: how each proposal's score is made (:mod:`hqov3d.selector.confidence`): by default the 2D score
            times a calibrated probability that the box is right, from the generator's own evidence.
    """

    classes: tuple[str, ...] = NOVEL_CLASSES
    method: str = "imcv"
    seeker: SeekerConfig = field(default_factory=SeekerConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    selector: SelectorConfig = field(default_factory=SelectorConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    priors: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    nms_iou: float = 0.1
    confidence: ConfidenceConfig = field(default_factory=ConfidenceConfig)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        self.classes = tuple(self.classes)
        self.priors = checked_priors(self.priors)

    def prior(self, cls: str, members: tuple[str, ...] = ()) -> np.ndarray:
        """(3,) size prior of a class (see :func:`hqov3d.classes.size_prior`).

        Raises:
            UnknownClassError: no prior; the message says how to add one.
        """
        return size_prior(cls, self.priors, members)


def propose_frame(frame: Frame, detections: list[Detection2D], cfg: ProposeConfig) -> dict:
    """Run one method on one frame's detections.

    Returns:
        dict with ``proposals`` (list of :class:`~hqov3d.data.records.Proposal`), ``skipped`` (detections without a
        box, with the reason), ``timings_ms`` per stage and ``detections`` (count).
    """
    timings = {"ground": 0.0, "localizer": 0.0, "selector": 0.0, "baseline": 0.0, "nms": 0.0}
    t = timer()
    ground = GroundModel.fit(frame.xyz, cfg.ground)
    points = frame.xyz[~ground.is_ground(frame.xyz)].astype(np.float64)
    timings["ground"] = t()
    projected: dict = {}
    found: list[ViewProposal] = []
    skipped = []
    official = official_inputs(frame, detections, cfg) if cfg.method == "baseline" else None
    outcomes = []  # (provenance base, item, reason) per detection, in order
    for i, det in enumerate(detections):
        cam = frame.cameras[det.camera]
        if det.camera not in projected and cfg.method != "baseline":  # the official Find n' projects every point
            projected[det.camera] = cam.project_points(points)
        proj = projected.get(det.camera)
        prior = cfg.prior(det.class_name)
        base = {"camera": det.camera, "box2d": [round(float(v), 2) for v in det.box], "score_2d": det.score,
                "label": det.label}
        if det.gt_index >= 0:
            base["gt_index"] = det.gt_index
        if cfg.method == "imcv":
            item, reason = imcv_detection(det, cam, proj, points, prior, ground, cfg, timings, base)
        elif cfg.method == "baseline":
            item, reason = official_detection(i, det, cam, prior, official, cfg, timings, base)
        else:
            item, reason = ray_detection(det, cam, proj, points, prior, cfg, timings, base)
        outcomes.append((base, item, reason))
    if cfg.method == "imcv":  # the continuous fit of every detection of the frame in one search
        pending = [i for i, (_, item, _) in enumerate(outcomes) if item is not None]
        for i, (item, reason) in zip(pending, finish_imcv([outcomes[i][1] for i in pending], ground, cfg, timings)):
            outcomes[i] = (outcomes[i][0], item, reason)
    for base, item, reason in outcomes:
        if item is None:
            skipped.append({**base, "reason": reason})
        else:
            found.append(item)
    t = timer()
    if cfg.method == "imcv":
        classes = {f.proposal.name for f in found}
        priors = {c: cfg.prior(c) for c in classes}
        limits = {c: size_limit(priors[c], cfg.localizer.size_tolerance) for c in classes}
        kept = fuse_views(found, points, ground, cfg.nms_iou, cfg.localizer.merge_gap, limits, priors, cfg.selector)
    elif cfg.method == "baseline-ray":
        kept = best_of_groups(found, cfg.nms_iou)
    else:  # one box per 2D box, nothing merged across cameras
        kept = [f.proposal for f in found]
        for prop in kept:
            prop.provenance["views"] = 1
    if kept:  # the evidence every confidence is built from (non-ground points for every method, as calibrated)
        inside = count_points_in_boxes(points, np.array([p.box for p in kept]))
        for prop, n in zip(kept, inside):
            prop.provenance.update(points_in_box=int(n), range_m=float(np.hypot(prop.box[0], prop.box[1])))
            prop.score = proposal_confidence(prop.score, prop.provenance, cfg.method, cfg.confidence)
    timings["nms"] = t()
    return {"proposals": kept, "skipped": skipped, "timings_ms": timings, "detections": len(detections)}


def _resolved_seeker(cfg: ProposeConfig) -> ProposeConfig:
    """``cfg`` with the seeker's file paths absolute (what the fingerprint compares)."""
    paths = {k: str(Path(v).resolve()) for k in ("detections", "model_dir", "sam_dir")
             if (v := getattr(cfg.seeker, k))}
    return dataclasses.replace(cfg, seeker=dataclasses.replace(cfg.seeker, **paths)) if paths else cfg


@dataclass
class ProposeJob(FrameJob):
    """``propose`` on one frame, in whichever process runs it."""

    spec: DatasetSpec
    cfg: ProposeConfig
    fingerprint: str
    out: str

    @property
    def method(self) -> str:
        return self.cfg.method

    @property
    def num_gpus(self) -> float:
        on_gpu = self.cfg.seeker.device.startswith("cuda") and (
            self.cfg.seeker.seeker in ("grounding-dino", "owlv2") or self.cfg.seeker.masks == "sam")
        return 1.0 if on_gpu else 0.0

    def build(self) -> ProposeWorker:
        return ProposeWorker(self.spec, self.cfg)


class ProposeWorker:
    """One process's dataset, seeker and mask source (models load once per process)."""

    def __init__(self, spec: DatasetSpec, cfg: ProposeConfig) -> None:
        self.dataset, self.cfg = spec.open(), cfg
        cmap = resolve_classes(cfg.classes, self.dataset.vocabulary, f"{self.dataset.kind} data")
        # GT2D matches annotations by their native names; detectors and detection files by the classes' own names
        self.classes = cmap.label_to_class() if cfg.seeker.seeker == "gt2d" else {c: c for c in cmap.classes}
        self.seeker = make_seeker(cfg.seeker)
        self.masks = make_mask_source(cfg.seeker, self.dataset.root)

    def process(self, record: FrameRecord) -> Frame:
        start = time.perf_counter()
        frame = self.dataset.load_frame(record.frame_id)
        if not frame.cameras:
            missing = ", ".join(str(p) for p in frame.meta.get("missing_images", [])) or "no camera in the data"
            raise DataError(f"the frame has no camera image ({missing}); propose finds objects in images",
                            frame.source or None, record.frame_id)
        t_load = time.perf_counter()
        dets = detections_for_frame(self.seeker, self.masks, frame, self.classes)
        t_seek = time.perf_counter()
        result = propose_frame(frame, dets, self.cfg)
        timings = {"load": (t_load - start) * 1e3, "seeker": (t_seek - t_load) * 1e3, **result["timings_ms"]}
        timings["total"] = (time.perf_counter() - start) * 1e3
        record.dataset, record.detections, record.lidar2global = frame.dataset, result["detections"], frame.lidar2global
        record.proposals, record.skipped, record.timings_ms = result["proposals"], result["skipped"], timings
        return frame


def run_propose(spec: DatasetSpec, cfg: ProposeConfig, out: str | Path, workers: int = 1,
                limit: int | None = None, progress: bool = True, backend: str = "local",
                ray_address: str | None = None, overwrite: bool = False) -> dict:
    """Propose boxes for every frame (or the first ``limit``) of a dataset, resumably (:func:`run_frames`); returns
    the summary (also ``out/summary.json``, see :mod:`hqov3d.pipeline.outputs`). ``out`` may not be or hold an
    input, and holds one run (:mod:`hqov3d.data.manifest`; ``overwrite`` replaces another run's files)."""
    from hqov3d.pipeline.ray_backend import resolved

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    out = Path(out)
    inputs = {"DATA": spec.path, "data root": spec.data_root, "detections file": cfg.seeker.detections,
              "model dir": cfg.seeker.model_dir, "SAM dir": cfg.seeker.sam_dir}
    check_apart(out, inputs, "propose")
    check_seeker_files(cfg.seeker)
    dataset = spec.open()
    cmap = resolve_classes(cfg.classes, dataset.vocabulary, f"{dataset.kind} data at {spec.path}")
    # the run's config carries every class's effective prior (the dataset's own where it has one)
    cfg = dataclasses.replace(cfg, priors={**cfg.priors, **{c: tuple(float(v) for v in cfg.prior(c, cmap.members[c]))
                                                             for c in cmap.classes}})
    frame_ids = dataset.frame_ids()[:limit] if limit else dataset.frame_ids()
    fp = fingerprint({"spec": resolved(spec), "cfg": _resolved_seeker(cfg)})  # ./data and /abs/data are one run
    if cfg.seeker.seeker == "file" and cfg.seeker.detections:
        from hqov3d.seeker.detections_file import load_detections

        unknown = set(load_detections(Path(cfg.seeker.detections), skip_invalid=True)) - set(dataset.frame_ids())
        if unknown:
            log.warning("%s: %d frames of the detections file are not in %s (e.g. %s)", cfg.seeker.detections,
                        len(unknown), spec.path, sorted(unknown)[:3])
    prepare_output(out, Manifest("propose", fp, inputs, list(frame_ids)),
                   overwrite)
    job = ProposeJob(resolved(spec) if backend == "ray" else spec, cfg, fp, str(out.resolve() if backend == "ray"
                                                                                else out))
    records, processed, wall = run_frames(job, frame_ids, workers, backend, ray_address, progress,
                                          desc=f"propose ({cfg.method})")
    summary = write_outputs(out, frame_ids, records, cfg.method)
    summary.update(classes={c: list(cmap.members[c]) for c in cmap.classes}, missing_frames=dataset.missing_frames(),
                   dataset=dataclasses.asdict(spec), fingerprint=fp, processed=len(processed), wall_seconds=wall,
                   workers=workers, backend=backend,
                   frames_per_second=len(processed) / wall if processed and wall > 0 else None,
                   config=dataclasses.asdict(cfg))
    write_atomic(out / "summary.json", json.dumps(summary, indent=1, default=str))
    return summary
