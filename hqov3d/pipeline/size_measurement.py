"""The measurement pass of ``propose`` (``sizes.mode = "data"``, :mod:`hqov3d.selector.sizes`): before the run, the
classes' sizes are measured on an even sample of its frames (``sizes.sample_frames``), and every frame is then
proposed with them.

Of the sampled frames' detections, those that could be well observed (a 2D box large enough and inside the image,
enough returns in it, near enough) are kept, at most ``sizes.max_instances`` a class spread evenly over the sample
(the estimate is a median: a few dozen instances give it, and measuring all would cost a pass of its own). They go
through IMCV with a wide size search: the lattice tries sizes from ``sizes.search[0]`` to ``sizes.search[1]`` times
the class's current size (the localizer's merge limit widened to match), and the continuous fit draws sizes with a
wider spread (``MEASURE_SIGMA``) so their proportions can change. The fitted boxes of the well-observed instances give
each class its size; where that moved the size by more than ``sizes.settle``, the pass runs again around the new
sizes (at most ``sizes.rounds`` rounds). A class with no prior starts from its detections (:func:`_cluster_starts`)
and searches twice as wide in the first round. :func:`hqov3d.pipeline.sizes.run_sizes` keeps the result in
``OUT/sizes.json``.
"""
from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from hqov3d.data.class_size import ClassSize
from hqov3d.geometry.boxes import points_in_boxes
from hqov3d.localizer import fitted_placement, localize, split_ground
from hqov3d.pipeline.generators import FrameInput, IMCVGenerator
from hqov3d.seeker import Detection2D
from hqov3d.selector.sizes import (
    SizeConfig,
    SizeObservation,
    clamp,
    estimate,
    observation,
    truncated,
)

log = logging.getLogger(__name__)
#: A class without a prior merges returns within this many times its 2D box's width at their depth.
REACH = 2.0
#: The depth of a detection's object: this quantile of its returns' depths.
NEAR = 0.2
#: A cluster shows two faces when its short side is at least this share of its long one.
L_SHAPE = 0.25
#: The measurement's continuous fit draws sizes with this spread (x the size; the run's own fit: 0.04).
MEASURE_SIGMA = 0.15


def sample(frame_ids: list[str], n: int) -> list[str]:
    """At most ``n`` of the frames, evenly spread over the run (all when fewer)."""
    if len(frame_ids) <= n:
        return list(frame_ids)
    return [frame_ids[i] for i in np.linspace(0, len(frame_ids) - 1, n).round().astype(int)]


def _observable(det: Detection2D, inp: FrameInput, cfg: SizeConfig) -> bool:
    """Whether a detection could be well observed, from what costs little: a 2D box large enough and inside the
    image, enough returns in its mask, and most of them near enough."""
    cam = inp.frame.cameras[det.camera]
    if det.box[3] - det.box[1] < cfg.min_box_px or truncated(det.box, cam.image_size, cfg.border_px):
        return False
    proj = inp.projection(det.camera)
    inside = np.flatnonzero(proj.in_image)
    inside = inside[det.contains(proj.uv[inside])]
    if len(inside) < cfg.min_points:
        return False
    return float(np.median(np.hypot(inp.points[inside, 0], inp.points[inside, 1]))) <= cfg.max_range


def _cluster_starts(inputs: list[FrameInput], classes: list[str], localizer) -> dict[str, np.ndarray]:
    """Per class without a prior, a first (long, short, height) from its detections. Each 2D box at the depth of
    the nearest returns in it (``NEAR`` quantile: the object, not the wall behind it) gives the object's height and
    its extent across the view; the localizer alone, merging within ``REACH`` times that width (not the physical
    bound), gives the box around its returns, where they lie at that depth. Long side: the upper quartile of
    max(returns' length, 2D width); short side: the upper quartile of the returns' width where they show two faces
    (an L, ``L_SHAPE``), else the lower quartile of the 2D widths (an object seen end-on shows its width); height: the
    median 2D height."""
    sizes: dict[str, list[np.ndarray]] = {c: [] for c in classes}
    for inp in inputs:
        for det in inp.detections:
            if det.class_name not in sizes:
                continue
            proj, cam = inp.projection(det.camera), inp.frame.cameras[det.camera]
            inside = np.flatnonzero(proj.in_image)
            inside = inside[det.contains(proj.uv[inside])]
            if len(inside) < 3:
                continue
            near = float(np.quantile(proj.depth[inside], NEAR))
            width_2d = (det.box[2] - det.box[0]) * near / cam.intrinsics[0, 0]
            height_2d = (det.box[3] - det.box[1]) * near / cam.intrinsics[1, 1]
            limit = clamp(np.full(3, REACH * width_2d)) / localizer.size_tolerance
            loc = localize(inp.points[inside], proj.uv[inside], det.box, cam, limit, localizer, fitted_placement,
                           indices=inside)
            b = None if loc is None or len(loc.localized.points) < 3 else loc.localized.box
            if b is None or float(np.quantile(proj.depth[loc.localized.indices], NEAR)) > near * 1.25:
                sizes[det.class_name].append(np.array([width_2d, np.nan, height_2d]))  # the returns are behind it
            else:
                sizes[det.class_name].append(np.array([max(b[3], b[4], width_2d), min(b[3], b[4]), height_2d,
                                                       max(b[3], b[4]), width_2d]))
    starts = {}
    for c, v in sizes.items():
        if v:
            long_side = np.quantile([x[0] for x in v], 0.75)
            two_faces = [x[1] for x in v if len(x) > 3 and x[1] >= L_SHAPE * x[3]]
            short = np.quantile(two_faces, 0.75) if len(two_faces) >= 3 else np.quantile(
                [x[-1] if len(x) > 3 else x[0] for x in v], 0.25)
            starts[c] = clamp(np.array([long_side, short, np.median([x[2] for x in v])]))
    return starts


def _generator(propose_cfg, search: tuple[float, float], steps: int) -> IMCVGenerator:
    """IMCV searching sizes from ``search[0]`` to ``search[1]`` times each class's size: ``steps`` lattice sizes,
    the localizer's merge limit widened to match, and a continuous fit whose sizes move (``MEASURE_SIGMA``) and
    change their proportions, which the lattice's scaled copies of the start cannot."""
    lo, hi = search
    fit = dataclasses.replace(propose_cfg.selector.fit, size_range=(lo, hi), sigma_size=MEASURE_SIGMA,
                              iterations=max(propose_cfg.selector.fit.iterations, 8))
    return IMCVGenerator(
        dataclasses.replace(propose_cfg.localizer, size_tolerance=propose_cfg.localizer.size_tolerance * hi),
        dataclasses.replace(propose_cfg.selector, size_scales=tuple(float(v) for v in np.geomspace(lo, hi, steps)),
                            num_yaws=12, fit=fit),
        propose_cfg.nms_iou)


def _capped(inputs: list[FrameInput], cap: int) -> None:
    """At most ``cap`` detections per class over ``inputs``, evenly spread over them (in place): the estimate is a
    median, and a few dozen instances give it; measuring them all would cost a pass of their own."""
    found: dict[str, list[tuple[int, int]]] = {}
    for f, inp in enumerate(inputs):
        for d, det in enumerate(inp.detections):
            found.setdefault(det.class_name, []).append((f, d))
    keep = set()
    for items in found.values():
        picks = items if len(items) <= cap else [items[i] for i in np.linspace(0, len(items) - 1, cap).round()
                                                 .astype(int)]
        keep.update(picks)
    for f, inp in enumerate(inputs):
        inp.detections = [det for d, det in enumerate(inp.detections) if (f, d) in keep]


def _observations(inputs: list[FrameInput], priors: dict[str, np.ndarray], generator: IMCVGenerator,
                  cfg: SizeConfig) -> dict[str, list[SizeObservation]]:
    out: dict[str, list[SizeObservation]] = {c: [] for c in priors}
    for inp in inputs:
        dets = [d for d in inp.detections if d.class_name in priors]
        if not dets:
            continue
        run = dataclasses.replace(inp, detections=dets, priors={d.class_name: priors[d.class_name] for d in dets},
                                  timings=dict(inp.timings))
        props, _ = generator.generate(run)
        if not props:
            continue
        inside = points_in_boxes(inp.points, np.array([p.box for p in props]))
        for i, prop in enumerate(props):
            cam = inp.frame.cameras[prop.view.camera]
            obs = observation(prop.box, prop.evidence.s_iou, inp.points[inside[:, i]], np.asarray(prop.view.box2d),
                              cam.image_size, cfg)
            if obs is not None:
                out[prop.name].append(obs)
    return out


def measure_sizes(load, detect, frame_ids: list[str], starts: dict[str, tuple | None], sources: dict[str, str],
                  propose_cfg, progress: bool = True) -> tuple[dict[str, ClassSize], dict]:
    """Each class's size measured on a sample of ``frame_ids`` (see the module docstring).

    Args:
        load: frame id -> loaded :class:`~hqov3d.data.frame.Frame` (None where it does not load: skipped).
        detect: frame -> its detections (the run's seeker and masks).
        starts: class -> its prior (l, w, h), or None for a class without one; sources: class -> where that came
            from (``table``, ``user``).
        propose_cfg: the run's :class:`~hqov3d.pipeline.propose.ProposeConfig` (its ``sizes``, localizer, selector,
            ground).

    Returns:
        class -> its :class:`ClassSize`, and what the pass did (frames, detections, rounds, seconds).
    """
    from tqdm import tqdm

    cfg: SizeConfig = propose_cfg.sizes
    started = time.perf_counter()
    inputs = []
    for fid in tqdm(sample(frame_ids, cfg.sample_frames), desc="propose: measuring sizes", unit="frame",
                    disable=not progress):
        frame = load(fid)
        if frame is None or not frame.cameras:
            continue
        ground, keep = split_ground(frame.xyz, propose_cfg.ground)
        inp = FrameInput(frame, [d for d in detect(frame) if d.class_name in starts], frame.xyz[keep].astype(
            np.float64), ground, {})
        inp.detections = [d for d in inp.detections if _observable(d, inp, cfg)]
        inputs.append(inp)
    _capped(inputs, cfg.max_instances)
    current = {c: None if s is None else np.asarray(s, dtype=np.float64) for c, s in starts.items()}
    from_clusters = _cluster_starts(inputs, [c for c, s in current.items() if s is None], propose_cfg.localizer)
    generator = _generator(propose_cfg, cfg.search, 7)
    # a class that starts from its clusters searches twice as wide, and more finely, in the first round
    first = _generator(propose_cfg, (cfg.search[0] ** 2, cfg.search[1] ** 2), 13)
    centre = {c: s if s is not None else from_clusters.get(c) for c, s in current.items()}
    sizes: dict[str, ClassSize] = {}
    rounds = 0
    for rounds in range(1, cfg.rounds + 1):
        priors = {c: s for c, s in centre.items() if s is not None}
        wide = {c for c in priors if current[c] is None and rounds == 1}
        observed = _observations(inputs, {c: s for c, s in priors.items() if c not in wide}, generator, cfg)
        if wide:
            observed.update(_observations(inputs, {c: priors[c] for c in wide}, first, cfg))
        moved = 0.0
        for c in starts:
            start = current[c]
            est = estimate(observed.get(c, []), start, cfg, sources.get(c, "table"), from_clusters.get(c))
            if est.source == "none" and c in from_clusters:
                est = ClassSize(tuple(float(v) for v in from_clusters[c]), "2D boxes")
            sizes[c] = est
            new = np.asarray(est.size)
            if centre.get(c) is not None:
                moved = max(moved, float(np.max(np.abs(np.log(new / centre[c])))))
            centre[c] = new
        if moved <= cfg.settle:
            break
    info = {"frames": len(inputs), "detections": sum(len(i.detections) for i in inputs), "rounds": rounds,
            "seconds": time.perf_counter() - started}
    return sizes, info
