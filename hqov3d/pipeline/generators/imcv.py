"""HQ-OV3D's IMCV Proposal Generator as one box generator: per detection the Object Localizer with every seed placed
by the Proposal Selector's lattice (seeds that merge into the same points share one placement), then one continuous
fit for all of the frame's detections in a single search, the projected-IoU test, and one box per object across
cameras (:func:`hqov3d.selector.fuse_views`)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from hqov3d.data.evidence import ClusterEvidence, View
from hqov3d.data.records import Proposal, SkippedDetection
from hqov3d.geometry.camera import Camera
from hqov3d.localizer import (
    Localization,
    LocalizerConfig,
    best_placement,
    fitted_placement,
    localize,
    run_merges,
    seed_merge_steps,
    size_limit,
)
from hqov3d.pipeline.generators.base import FrameInput, detection_view, timer
from hqov3d.seeker import Detection2D
from hqov3d.selector import (
    LatticeProblem,
    Selection,
    SelectorConfig,
    ViewProposal,
    fit_problem,
    fuse_views,
    refine_selections,
    select,
    select_many,
)
from hqov3d.selector.sizes import SizeConfig, observation


@dataclass
class _Pending:
    """A detection localized and placed on the lattice, waiting for the frame's one batched continuous fit."""

    best: Localization
    selection: Selection | None
    det: Detection2D
    camera: Camera
    view: View
    context: np.ndarray | None


@dataclass
class IMCVGenerator:
    """IMCV with its localizer and selector settings; ``nms_iou``: boxes of one class overlapping more in BEV are
    views of one object."""

    localizer: LocalizerConfig
    selector: SelectorConfig
    nms_iou: float = 0.1
    sizes: SizeConfig | None = None  # free_fit: a well-observed object's size searched over sizes.search
    method: ClassVar[str] = "imcv"

    def generate(self, inp: FrameInput) -> tuple[list[Proposal], list[SkippedDetection]]:
        outcomes: list[tuple[View, _Pending | ViewProposal | None, str | None]] = []
        if self.selector.enabled and not np.isfinite(self.localizer.stop_iou):
            outcomes.extend(self._localize_frame(inp))
        else:  # the fitted box alone, or a seed loop that stops on a placement: one detection at a time
            for det in inp.detections:
                view = detection_view(det)
                item, reason = self._localize(det, inp, view)
                outcomes.append((view, item, reason))
        pending = [i for i, (_, item, _) in enumerate(outcomes) if item is not None]
        for i, (item, reason) in zip(pending, self._finish([outcomes[i][1] for i in pending], inp)):
            outcomes[i] = (outcomes[i][0], item, reason)
        found = [item for _, item, _ in outcomes if item is not None]
        skipped = [SkippedDetection(view, reason) for view, item, reason in outcomes if item is None]
        t = timer()
        classes = {f.proposal.name for f in found}
        limits = {c: size_limit(inp.priors[c], self.localizer.size_tolerance) for c in classes}
        kept = fuse_views(found, inp.points, inp.ground, self.nms_iou, self.localizer.merge_gap, limits,
                          {c: inp.priors[c] for c in classes}, self.selector)
        inp.timings["nms"] += t()
        return kept, skipped

    def _localize_frame(self, inp: FrameInput) -> list[tuple[View, _Pending | None, str | None]]:
        """The localizer and the lattice for every detection of the frame: each detection's merge from every seed,
        then every distinct merged point set of every detection placed in one batch (the same boxes as
        :meth:`_localize` one detection at a time, in a fraction of the numpy calls)."""
        t = timer()
        masks: list[tuple[np.ndarray, int]] = []  # per detection: the points in its mask, its number of seeds
        steps, views = [], []
        for det in inp.detections:
            proj = inp.projection(det.camera)
            inside = np.flatnonzero(proj.in_image)
            inside = inside[det.contains(proj.uv[inside])]
            seeds = seed_merge_steps(inp.points[inside], proj.uv[inside], det.box, inp.priors[det.class_name],
                                     self.localizer, indices=inside)
            steps += seeds
            views += [(det.box, inp.frame.cameras[det.camera])] * len(seeds)
            masks.append((inside, len(seeds)))
        done = iter(run_merges(steps, views))  # every seed of every detection side by side
        merged = [(inside, [next(done) for _ in range(n)]) for inside, n in masks]
        inp.timings["localizer"] += t()
        t = timer()
        problems: list[LatticeProblem] = []
        slots: list[list[int]] = []  # per detection, per seed: its problem (seeds merging the same points share one)
        for det, (_, merges) in zip(inp.detections, merged):
            own: dict[bytes, int] = {}
            views = [(det.box, inp.frame.cameras[det.camera])]
            slot = []
            for loc in merges:
                key = np.sort(loc.indices).tobytes()
                if key not in own:
                    own[key] = len(problems)
                    problems.append(LatticeProblem(loc.points, loc.box, views, inp.priors[det.class_name]))
                slot.append(own[key])
            slots.append(slot)
        selections = select_many(problems, inp.ground, self.selector)
        inp.timings["selector"] += t()
        out: list[tuple[View, _Pending | None, str | None]] = []
        for det, (inside, merges), slot in zip(inp.detections, merged, slots):
            view = detection_view(det)
            chosen = [selections[k] for k in slot]
            best = best_placement(merges, [(sel.box, sel.s_total, sel.s_iou, sel.evidence()) for sel in chosen])
            if best is None:
                out.append((view, None, "no LiDAR points in the mask"))
                continue
            out.append((view, _Pending(best, chosen[best.seed], det, inp.frame.cameras[det.camera], view,
                                       self._context(inside, best, inp)), None))
        return out

    def _context(self, inside: np.ndarray, best: Localization, inp: FrameInput) -> np.ndarray | None:
        """The other returns in the mask: only the free-space term reads them."""
        if self.selector.fit.w_free == 0:
            return None
        return inp.points[np.setdiff1d(inside, best.localized.indices, assume_unique=True)]

    def _localize(self, det: Detection2D, inp: FrameInput, view: View) -> tuple[_Pending | None, str | None]:
        """The localizer and the lattice for one detection, placing each seed as it goes."""
        t = timer()
        cam, proj, prior = inp.frame.cameras[det.camera], inp.projection(det.camera), inp.priors[det.class_name]
        inside = np.flatnonzero(proj.in_image)
        inside = inside[det.contains(proj.uv[inside])]
        select_ms = [0.0]
        lattice: dict[bytes, Selection] = {}  # the lattice's selection per merged point set

        def key(loc) -> bytes:
            return np.sort(loc.indices).tobytes()

        def place(loc):
            if not self.selector.enabled:
                return fitted_placement(loc)
            t_sel = timer()
            sel = lattice.get(key(loc))
            if sel is None:
                sel = lattice[key(loc)] = select(loc.points, loc.box, [(det.box, cam)], prior, inp.ground,
                                                 self.selector, refine=False)
            select_ms[0] += t_sel()
            return sel.box, sel.s_total, sel.s_iou, sel.evidence()

        best = localize(inp.points[inside], proj.uv[inside], det.box, cam, prior, self.localizer, place,
                        indices=inside)
        inp.timings["localizer"] += t() - select_ms[0]
        inp.timings["selector"] += select_ms[0]
        if best is None:
            return None, "no LiDAR points in the mask"
        return _Pending(best, lattice.get(key(best.localized)), det, cam, view, self._context(inside, best, inp)), None

    def _size_range(self, p: _Pending) -> tuple[float, float] | None:
        """A wide size search for an object whose evidence pins its extent (``sizes.free_fit``), else None."""
        sizes = self.sizes
        if sizes is None or sizes.mode != "data" or not sizes.free_fit:
            return None
        obs = observation(p.selection.box, p.selection.s_iou, p.best.localized.points, p.det.box,
                          p.camera.image_size, sizes)
        return tuple(sizes.search) if obs is not None and obs.footprint else None  # both sides in view

    def _finish(self, pending: list[_Pending], inp: FrameInput) -> list[tuple[ViewProposal | None, str | None]]:
        """The continuous fit of every pending detection in one search, the projected-IoU test, the proposals."""
        t = timer()
        fit = [i for i, p in enumerate(pending) if p.selection is not None and self.selector.refine]
        if fit:
            problems = [fit_problem(pending[i].best.localized.points, pending[i].selection,
                                    [(pending[i].det.box, pending[i].camera)], inp.priors[pending[i].det.class_name],
                                    pending[i].context, self._size_range(pending[i])) for i in fit]
            for i, sel in zip(fit, refine_selections(problems, [pending[i].selection for i in fit], inp.ground,
                                                     self.selector)):
                best = pending[i].best
                if sel.s_iou < self.selector.min_iou <= best.s_iou:
                    # the fit traded projected IoU for coverage below the test the lattice's box passes: keep it
                    best.evidence = dataclasses.replace(best.evidence, fit_rejected=True)
                    continue
                best.box, best.rank, best.s_iou, best.evidence = sel.box, sel.s_total, sel.s_iou, sel.evidence()
        inp.timings["selector"] += t()
        out: list[tuple[ViewProposal | None, str | None]] = []
        for p in pending:
            best, loc = p.best, p.best.localized
            if best.s_iou < self.selector.min_iou:
                out.append((None, f"no cluster's box projects onto the 2D box with IoU >= {self.selector.min_iou}"))
                continue
            cluster = ClusterEvidence(loc.s_geo, loc.s_iou, loc.candidates, loc.clusters, loc.merged,
                                      int(len(loc.points)), best.seed)
            evidence = dataclasses.replace(best.evidence, cluster=cluster)
            prop = Proposal(np.asarray(best.box, dtype=np.float64), p.det.class_name, float(p.det.score), p.view,
                            evidence)
            out.append((ViewProposal(prop, best.rank, loc.indices, [(p.det.box, p.camera)]), None))
        return out
