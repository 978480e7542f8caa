"""``hqov3d propose``: per frame, seeker -> ground removal -> the configured box generator
(:mod:`hqov3d.pipeline.generators`: IMCV, the official Find n' Propagate box seeker or its ray variant) -> proposals
with typed evidence and a calibrated confidence. This module only wires the components together;
:mod:`hqov3d.pipeline.runner` runs it over a dataset and :mod:`hqov3d.pipeline.outputs` says what it writes."""
from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hqov3d.baseline import BaselineConfig
from hqov3d.classes import NOVEL_CLASSES, checked_priors, resolve_classes, size_prior
from hqov3d.config import Settings, fingerprint, setting
from hqov3d.data import DatasetSpec
from hqov3d.data.frame import Frame
from hqov3d.data.manifest import RunFolder
from hqov3d.data.records import FrameRecord, Proposal, SkippedDetection
from hqov3d.data.run_summary import RunSummary
from hqov3d.errors import DataError
from hqov3d.geometry.boxes import count_points_in_boxes
from hqov3d.localizer import GroundConfig, LocalizerConfig, split_ground
from hqov3d.pipeline.generators import METHODS, BoxGenerator, FrameInput, make_generator, timer
from hqov3d.pipeline.outputs import write_outputs
from hqov3d.pipeline.ray_backend import resolved
from hqov3d.pipeline.runner import Job, RunOptions, WorkItem, frame_items, run_items
from hqov3d.pipeline.sizes import class_starts, run_sizes
from hqov3d.seeker import (
    Detection2D,
    SeekerConfig,
    check_seeker_files,
    detections_for_frame,
    make_mask_source,
    make_seeker,
)
from hqov3d.selector import SelectorConfig
from hqov3d.selector.confidence import ConfidenceConfig, proposal_confidence
from hqov3d.selector.sizes import SizeConfig

log = logging.getLogger(__name__)


@dataclass
class ProposeConfig(Settings):
    """Everything ``hqov3d propose`` does (defaults: the paper's novel classes, GT2D boxes, box masks).

    Attributes:
        classes: classes to propose boxes for: dataset classes, or any name for a 2D detector or detections file.
        method: ``imcv`` (HQ-OV3D's generator), ``baseline`` (the official Find n' Propagate box seeker) or
            ``baseline-ray`` (this project's earlier variant of it); see :mod:`hqov3d.pipeline.generators`.
        baseline: both baselines' settings (:class:`~hqov3d.baseline.BaselineConfig`).
        priors: class -> (l, w, h) in metres, overriding the built-in priors (the paper's Appendix table and the
            native classes' in :data:`hqov3d.classes.PRIORS`); a start for the size measurement, or the size as it
            is with ``sizes.mode = "fixed"``. A run's recorded config carries every class's size as used.
        nms_iou: proposals of one class overlapping more than this in BEV are one object (seen by two cameras);
            ``imcv`` and ``baseline-ray`` only (the official Find n' merges nothing across cameras).
        confidence: how each proposal's score is made (:mod:`hqov3d.selector.confidence`): by default a calibrated
            probability that the box is right, from the generator's own evidence and the 2D score.
        sizes: how each class's size is found (:mod:`hqov3d.selector.sizes`): measured from the run's
            well-observed instances (``data``, the default), or the prior as given (``fixed``, the paper's protocol).
    """

    classes: tuple[str, ...] = NOVEL_CLASSES
    method: str = setting("imcv", choices=METHODS)
    seeker: SeekerConfig = field(default_factory=SeekerConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    selector: SelectorConfig = field(default_factory=SelectorConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    priors: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    nms_iou: float = setting(0.1, ge=0.0, le=1.0)
    confidence: ConfidenceConfig = field(default_factory=ConfidenceConfig)
    sizes: SizeConfig = field(default_factory=SizeConfig)

    def check(self) -> None:
        self.priors = checked_priors(self.priors)

    def prior(self, cls: str, members: tuple[str, ...] = ()) -> np.ndarray:
        """(3,) size prior of a class (see :func:`hqov3d.classes.size_prior`).

        Raises:
            UnknownClassError: no prior; the message says how to add one.
        """
        return size_prior(cls, self.priors, members)

    def generator(self) -> BoxGenerator:
        """The box generator of :attr:`method` with its settings."""
        return make_generator(self.method, self.localizer, self.selector, self.baseline, self.nms_iou, self.sizes)


@dataclass
class FrameProposals:
    """What ``propose`` made of one frame: its proposals, the detections that gave no box (with the reason), ms per
    stage and how many detections there were."""

    proposals: list[Proposal]
    skipped: list[SkippedDetection]
    timings_ms: dict[str, float]
    detections: int


def propose_frame(frame: Frame, detections: list[Detection2D], cfg: ProposeConfig,
                  generator: BoxGenerator | None = None) -> FrameProposals:
    """One frame's detections through ground removal, the box generator (``cfg.generator()`` unless given) and the
    confidence (:func:`hqov3d.selector.confidence.proposal_confidence`, on the points in each box)."""
    generator = generator or cfg.generator()
    t = timer()
    ground, keep = split_ground(frame.xyz, cfg.ground)
    points = frame.xyz[keep].astype(np.float64)
    inp = FrameInput(frame, detections, points, ground, {d.class_name: cfg.prior(d.class_name) for d in detections})
    inp.timings["ground"] = t()
    kept, skipped = generator.generate(inp)
    t = timer()
    if kept:  # the evidence every confidence is built from (non-ground points for every method, as calibrated)
        inside = count_points_in_boxes(points, np.array([p.box for p in kept]))
        for prop, n in zip(kept, inside):
            prop.evidence.points_in_box, prop.evidence.range_m = int(n), float(np.hypot(prop.box[0], prop.box[1]))
            prop.score = proposal_confidence(prop.score, prop.evidence, generator.method, cfg.confidence)
    inp.timings["nms"] += t()
    return FrameProposals(kept, skipped, inp.timings, len(detections))


def _resolved_seeker(cfg: ProposeConfig) -> ProposeConfig:
    """``cfg`` with the seeker's file paths absolute (what the fingerprint compares)."""
    paths = {k: str(Path(v).resolve()) for k in ("detections", "model_dir", "sam_dir")
             if (v := getattr(cfg.seeker, k))}
    return dataclasses.replace(cfg, seeker=dataclasses.replace(cfg.seeker, **paths)) if paths else cfg


@dataclass
class ProposeJob(Job):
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
        # a detections file was read by the run: its records come with each frame's item, the file is not read again
        return ProposeWorker(self.spec, self.cfg, {} if self.cfg.seeker.seeker == "file" else None)


@dataclass(frozen=True)
class FrameDetections(WorkItem):
    """A frame's item with the frame's records of the run's detections file (the only ones its worker gets)."""

    detections: tuple[dict, ...] = ()


def detection_items(frame_ids: list[str], by_frame: dict[str, list[dict]] | None) -> list[WorkItem]:
    """One item per frame, carrying its detections file records where the run has a file (``by_frame``)."""
    if by_frame is None:
        return frame_items(frame_ids)
    return [FrameDetections(f, (f,), tuple(by_frame.get(f, ()))) for f in frame_ids]


def run_classes(cfg: ProposeConfig, dataset, where: str = "this dataset"):
    """The run's classes resolved on the dataset's names: with a 2D detector or a detections file any name is a
    class (free text: its prompt and the label it matches), with GT2D only those the annotations have."""
    return resolve_classes(cfg.classes, dataset.vocabulary, where, open_vocabulary=cfg.seeker.seeker != "gt2d")


class ProposeWorker:
    """One process's dataset, seeker, mask source and box generator (models load once per process). ``detections``:
    the records of the ``file`` seeker's file, already read (by frame; None: the seeker reads the file)."""

    def __init__(self, spec: DatasetSpec, cfg: ProposeConfig,
                 detections: dict[str, list[dict]] | None = None) -> None:
        self.dataset, self.cfg, self.generator = spec.open(), cfg, cfg.generator()
        cmap = run_classes(cfg, self.dataset, f"{self.dataset.kind} data")
        # GT2D matches annotations by their native names; detectors and detection files by the classes' own names
        self.classes = cmap.label_to_class() if cfg.seeker.seeker == "gt2d" else {c: c for c in cmap.classes}
        self.seeker = make_seeker(cfg.seeker, detections)
        self.masks = make_mask_source(cfg.seeker, self.dataset.root)

    def process(self, item: WorkItem, record) -> list[tuple[FrameRecord, Frame]]:
        rec = record(item.name)
        if isinstance(item, FrameDetections):  # the frame's records came with it: the seeker holds only those
            self.seeker.by_frame = {rec.frame_id: list(item.detections)}
        start = time.perf_counter()
        frame = self.dataset.load_frame(rec.frame_id)
        if not frame.cameras:
            missing = ", ".join(str(p) for p in frame.meta.get("missing_images", [])) or "no camera in the data"
            raise DataError(f"the frame has no camera image ({missing}); propose finds objects in images",
                            frame.source or None, rec.frame_id)
        t_load = time.perf_counter()
        dets = detections_for_frame(self.seeker, self.masks, frame, self.classes)
        t_seek = time.perf_counter()
        result = propose_frame(frame, dets, self.cfg, self.generator)
        timings = {"load": (t_load - start) * 1e3, "seeker": (t_seek - t_load) * 1e3, **result.timings_ms}
        timings["total"] = (time.perf_counter() - start) * 1e3
        rec.dataset, rec.detections, rec.lidar2global = frame.dataset, result.detections, frame.lidar2global
        rec.proposals, rec.skipped, rec.timings_ms = result.proposals, result.skipped, timings
        return [(rec, frame)]


def read_run_detections(cfg: ProposeConfig, frame_ids: list[str], where: str) -> dict[str, list[dict]] | None:
    """The run's frames' records of its detections file, read and validated once, here (strict: a bad record stops
    the run before any work; the frames of the file that the run lacks are dropped with a warning); None without
    one."""
    if cfg.seeker.seeker != "file" or not cfg.seeker.detections:
        return None
    from hqov3d.seeker.detections_file import load_detections

    return load_detections(Path(cfg.seeker.detections), cfg.seeker.skip_invalid, set(frame_ids), where)


def run_propose(spec: DatasetSpec, cfg: ProposeConfig, out: str | Path, run: RunOptions | None = None,
                progress: bool = True, overwrite: bool = False) -> RunSummary:
    """Propose boxes for every frame (or the first ``run.limit``) of a dataset, resumably
    (:func:`~hqov3d.pipeline.runner.run_items`); returns the summary (also ``out/summary.json``). ``out`` may not be
    or hold an input, and holds one run (:class:`~hqov3d.data.manifest.RunFolder`; ``overwrite`` replaces another
    run's files)."""
    run = run or RunOptions()
    out = Path(out)
    inputs = {"DATA": spec.path, "data root": spec.data_root, "detections file": cfg.seeker.detections,
              "model dir": cfg.seeker.model_dir, "SAM dir": cfg.seeker.sam_dir}
    folder = RunFolder(out, "propose", inputs)
    check_seeker_files(cfg.seeker)
    dataset = spec.open()
    cmap = run_classes(cfg, dataset, f"{dataset.kind} data at {spec.path}")
    # the fingerprint covers every class's prior as a start (the dataset's own where it has one)
    starts, sources = class_starts(cfg, cmap)
    cfg = dataclasses.replace(cfg, priors={**cfg.priors, **{c: s for c, s in starts.items() if s is not None}})
    frame_ids = dataset.frame_ids()[:run.limit] if run.limit else dataset.frame_ids()
    fp = fingerprint({"spec": resolved(spec), "cfg": _resolved_seeker(cfg)})  # ./data and /abs/data are one run
    detections = read_run_detections(cfg, frame_ids, f"the first {run.limit} frames of {spec.path}" if run.limit
                                     else spec.path)
    folder.claim(fp, frame_ids, overwrite)
    started = time.perf_counter()
    built: list[ProposeWorker] = []  # this process's worker, made only where the measurement needs one

    def worker() -> ProposeWorker:
        if not built:
            built.append(ProposeWorker(spec, cfg, detections))
        return built[0]

    sizes = run_sizes(cfg, cmap, starts, sources, worker, frame_ids, out, fp, progress)
    measured = time.perf_counter() - started
    # the run's config carries every class's size as used: what track and refine take on
    cfg = dataclasses.replace(cfg, priors={**cfg.priors, **{c: s.size for c, s in sizes.items()}})
    remote = run.backend == "ray"
    job = ProposeJob(resolved(spec) if remote else spec, cfg, fp, str(out.resolve() if remote else out))
    local = built[0] if built and run.workers <= 1 and not remote else None
    if local is not None:
        local.cfg = cfg
    if local is not None:  # this process's worker already holds every frame's records: items need not carry them
        detections = None
    result = run_items(job, detection_items(frame_ids, detections), run, progress, desc=f"propose ({cfg.method})",
                       local_worker=local)
    config = dataclasses.asdict(cfg)
    wall = result.wall_seconds + measured
    summary = RunSummary("propose", cfg.method, fp, list(cmap.classes),
                         {c: list(cmap.members[c]) for c in cmap.classes}, dataclasses.asdict(spec), config, config,
                         wall_seconds=wall, processed=len(result.processed), workers=run.workers,
                         backend=run.backend, missing_frames=dataset.missing_frames(),
                         frames_per_second=len(result.processed) / wall if result.processed and wall > 0 else None,
                         class_sizes=dict(sizes), sizing_seconds=measured)
    write_outputs(out, frame_ids, result.records, summary)
    folder.write_summary(summary)
    return summary
