"""Training frames of the denoiser: base-class boxes of one or more datasets, cached, augmented, rasterised.

Several datasets train one model (``hqov3d train-denoiser A B C``): each is opened with its own loader, its base
classes resolve against its own names (:func:`base_native_names`), and frames are indexed ``0..N-1`` over the
datasets in the order given. Novel-class ground truth of every dataset never reaches a batch.

Sensor differences (nuScenes 32 beams, KITTI 64, Argoverse 2 x 32; intensities 0-255 or 0-1): ``bev.intensity``
normalises the intensity channel (:mod:`hqov3d.denoiser.bev`), and the optional augmentations thin a frame the way a
sparser sensor would: ``train.point_dropout`` drops a random share of the points, ``train.beam_dropout`` whole beams
(where the points carry a ``ring`` channel), ``train.range_thinning`` keeps a point at range r with probability
``exp(-range_thinning * r / 50)``. Every draw depends only on (seed, epoch, frame index), as before.

Proposal pairs (``train.proposal_pairs > 0``): a frame may also carry the proposal generator's own boxes for its
base-class objects (``proposals``: per dataset, frame id -> (P, 7) boxes and P native names, from
:func:`hqov3d.pipeline.train.base_proposals`). Each is matched to the base box of its class it overlaps most in BEV
(at least ``train.proposal_min_iou``, else it is a false box, index -1, whose only target is a predicted IoU of 0);
one matched to a base box too sparse to train on is left out. Gaussian noise around ground truth is not what IMCV's
errors look like (they are systematic: the visible face, the wrong cluster, a flipped heading), and these pairs are.
"""
from __future__ import annotations

import logging

import numpy as np
import torch

from hqov3d.classes import BASE_CLASSES, resolve_present
from hqov3d.data import DatasetSpec
from hqov3d.denoiser.bev import bev_input
from hqov3d.denoiser.config import DenoiserConfig
from hqov3d.errors import DataError, UnknownClassError
from hqov3d.geometry.boxes import count_points_in_boxes, wrap_angle
from hqov3d.geometry.iou import bev_iou

log = logging.getLogger(__name__)


def base_native_names(dataset, cfg: DenoiserConfig, strict: bool = True,
                      native_elsewhere: frozenset[str] = frozenset()) -> tuple[frozenset[str], frozenset[str]]:
    """The dataset's native names of the base and of the novel classes (:func:`hqov3d.classes.resolve_classes`).

    Base or novel names the dataset lacks are left out (the paper's split names nuScenes classes; with several
    datasets a class may exist in one only, and ``native_elsewhere`` holds the other datasets' own names, which
    never reach this one through a nuScenes mapping).

    Raises:
        UnknownClassError: ``strict`` and none of the base classes is in the dataset, or a native class is both
            base and novel.
    """
    return _resolve_split(dataset, cfg, strict, native_elsewhere)[:2]


def _resolve_split(dataset, cfg: DenoiserConfig, strict: bool, native_elsewhere: frozenset[str]
                   ) -> tuple[frozenset[str], frozenset[str], list[str]]:
    """:func:`base_native_names` and the base classes the dataset lacks."""
    where = f"{dataset.kind} data at {dataset.root}"
    base, lacking = resolve_present(cfg.base_classes, dataset.vocabulary, where, native_elsewhere)
    if base is None and strict:
        raise UnknownClassError(f"none of the base classes {', '.join(cfg.base_classes)} is in {where}: its classes "
                                f"are {', '.join(dataset.vocabulary)}")
    if lacking:
        log.info("base classes not in %s: %s", where, ", ".join(lacking))
    novel, _ = resolve_present(cfg.novel_classes, dataset.vocabulary, where, native_elsewhere)
    base_names = frozenset(n for ns in base.members.values() for n in ns) if base else frozenset()
    novel_names = frozenset(n for ns in novel.members.values() for n in ns) if novel else frozenset()
    if base_names & novel_names:
        raise UnknownClassError(f"{', '.join(sorted(base_names & novel_names))} would be both base and novel")
    return base_names, novel_names, lacking


def training_targets(frame, cfg: DenoiserConfig, base_names: frozenset[str],
                     novel_names: frozenset[str]) -> tuple[np.ndarray, list[str]]:
    """The frame's base-class boxes (native names in ``base_names``) with at least ``train.min_points`` points:
    (M, 7) and M native names."""
    keep = training_mask(frame, cfg, base_names, novel_names)
    return frame.gt_boxes[keep], list(np.array(frame.gt_names, dtype=object)[keep])


def training_mask(frame, cfg: DenoiserConfig, base_names: frozenset[str], novel_names: frozenset[str]) -> np.ndarray:
    """(G,) which of the frame's ground-truth boxes :func:`training_targets` trains on."""
    names = np.array(frame.gt_names, dtype=object)
    keep = np.isin(names, list(base_names))
    num = frame.gt_num_points
    if num is None and keep.any():  # KITTI / Argoverse labels do not say: count the returns
        num = np.zeros(len(names), np.int64)
        num[keep] = count_points_in_boxes(frame.xyz, frame.gt_boxes[keep])
    if num is not None:
        keep &= num >= cfg.train.min_points
    leaked = set(names[keep]) & (novel_names | set(cfg.novel_classes))
    if leaked:  # a class both base and novel (the config refuses that, but a dataset's vocabulary may map onto both)
        raise DataError(f"novel ground truth would reach training ({sorted(leaked)}): a class cannot be both base "
                        "and novel", frame.source or None, frame.frame_id)
    return keep


def thin_points(xyz: np.ndarray, ring: np.ndarray | None, cfg, rng: np.random.Generator) -> np.ndarray:
    """(N,) which points a sparser sensor would have kept (see the module docstring); all with the defaults."""
    keep = np.ones(len(xyz), bool)
    if cfg.point_dropout > 0:
        keep &= rng.random(len(xyz)) >= cfg.point_dropout
    if cfg.beam_dropout > 0 and ring is not None:
        beams = np.unique(ring.astype(np.int64))
        dropped = beams[rng.random(len(beams)) < cfg.beam_dropout]
        keep &= ~np.isin(ring.astype(np.int64), dropped)
    if cfg.range_thinning > 0:
        r = np.hypot(xyz[:, 0], xyz[:, 1])
        keep &= rng.random(len(xyz)) < np.exp(-cfg.range_thinning * r / 50.0)
    return keep


def match_proposals(proposals: np.ndarray, proposal_names: list[str], boxes: np.ndarray, names: list[str],
                    min_iou: float) -> np.ndarray:
    """(P,) index of the box of (M, 7) ``boxes`` of the same class each of (P, 7) ``proposals`` overlaps most in
    BEV, -1 where none overlaps at least ``min_iou``."""
    match = np.full(len(proposals), -1, dtype=np.int64)
    if len(proposals) == 0 or len(boxes) == 0:
        return match
    iou = bev_iou(np.asarray(proposals, dtype=np.float64), np.asarray(boxes, dtype=np.float64))
    iou[np.array(proposal_names, dtype=object)[:, None] != np.array(names, dtype=object)[None, :]] = 0.0
    best = iou.argmax(1)
    ok = iou[np.arange(len(proposals)), best] >= min_iou
    match[ok] = best[ok]
    return match


def dataset_splits(datasets: list, cfg: DenoiserConfig) -> list[tuple[frozenset[str], frozenset[str], list[str]]]:
    """Per dataset: its native base names, novel names and the base classes it lacks. With several datasets a
    class may exist in one only, and another dataset's own names never reach it through a nuScenes mapping."""
    native = frozenset(n for d in datasets for n in d.vocabulary) if len(datasets) > 1 else frozenset()
    return [_resolve_split(d, cfg, len(datasets) == 1, native - set(d.vocabulary)) for d in datasets]


class FrameSet(torch.utils.data.Dataset):
    """Training frames as (BEV input, base boxes, priors, super categories, names, index, proposal pairs, (N, 3)
    points as rasterised).

    With ``augment`` every access rotates the whole frame about the sensor by a random yaw, mirrors it across the
    x axis half of the time, shifts it by up to ``augment_shift`` metres and thins it (module docstring), then
    rasterises it: a small dataset otherwise teaches the network its scenes by heart instead of how boxes sit on
    returns. The draw depends only on (seed, epoch, frame), so it is the same whatever the worker count. Small
    datasets stay cached in memory.
    """

    def __init__(self, specs: DatasetSpec | list[DatasetSpec], cfg: DenoiserConfig, augment: bool = True,
                 cache_limit: int = 2048, proposals: list[dict[str, tuple[np.ndarray, list[str]]]] | None = None):
        self.specs = [specs] if isinstance(specs, DatasetSpec) else list(specs)
        self.cfg, self.augment = cfg, augment
        if proposals is not None and len(proposals) != len(self.specs):
            raise ValueError(f"need one proposal table per dataset: {len(proposals)} for {len(self.specs)}")
        self.proposals = proposals
        self._datasets: list | None = None
        self.ids: list[tuple[int, str]] = []
        self.names: list[tuple[frozenset[str], frozenset[str]]] = []
        datasets = [spec.open() for spec in self.specs]
        missing = set(cfg.base_classes)  # the base classes no dataset has
        for k, (dataset, (base, novel, lacking)) in enumerate(zip(datasets, dataset_splits(datasets, cfg))):
            self.ids += [(k, f) for f in dataset.frame_ids()]
            self.names.append((base, novel))
            missing &= set(lacking)
        if not any(base for base, _ in self.names):
            raise UnknownClassError(f"none of the base classes {', '.join(cfg.base_classes)} is in any of "
                                    f"{', '.join(s.path for s in self.specs)}")
        if missing and len(datasets) > 1 and tuple(cfg.base_classes) != BASE_CLASSES:  # named by the user
            raise UnknownClassError(f"base classes {', '.join(c for c in cfg.base_classes if c in missing)} are in "
                                    f"none of the datasets {', '.join(s.path for s in self.specs)}")
        self.cache: dict[int, tuple] | None = {} if len(self.ids) <= cache_limit else None
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.ids)

    def _raw(self, i: int) -> tuple:
        if self.cache is not None and i in self.cache:
            return self.cache[i]
        if self._datasets is None:
            self._datasets = [spec.open() for spec in self.specs]
        k, frame_id = self.ids[i]
        frame = self._datasets[k].load_frame(frame_id)
        keep = training_mask(frame, self.cfg, *self.names[k])
        boxes, names = frame.gt_boxes[keep], list(np.array(frame.gt_names, dtype=object)[keep])
        intensity = frame.channel("intensity") if "intensity" in frame.point_channels else None
        ring = frame.channel("ring") if "ring" in frame.point_channels else None
        priors = np.array([self.cfg.prior(n) for n in names]).reshape(-1, 3)
        supers = np.array([self.cfg.super_category(n) for n in names], dtype=np.int64)
        pairs = self.proposal_pairs(k, frame, keep)
        raw = (frame.xyz.copy(), intensity, ring, boxes, priors, supers, pairs, names)
        if self.cache is not None:
            self.cache[i] = raw
        return raw

    def proposal_pairs(self, k: int, frame, keep: np.ndarray) -> tuple:
        """The frame's proposal pairs: (P, 7) proposals, (P, 3) priors, (P,) super categories, (P,) index of the
        matched training box (``keep`` marks them among the frame's boxes) or -1 for a false proposal."""
        found = (self.proposals[k].get(frame.frame_id) if self.proposals else None) or (np.zeros((0, 7)), [])
        pboxes, pnames = np.asarray(found[0], dtype=np.float64).reshape(-1, 7), list(found[1])
        names = np.array(frame.gt_names, dtype=object)
        base = np.isin(names, list(self.names[k][0]))
        every = match_proposals(pboxes, pnames, frame.gt_boxes[base], list(names[base]),
                                self.cfg.train.proposal_min_iou)
        match = np.full(len(every), -1, dtype=np.int64)
        hit = every >= 0
        matched = np.flatnonzero(base)[every[hit]]  # the matched boxes among all the frame's boxes
        match[hit] = np.where(keep[matched], np.cumsum(keep)[matched] - 1, -2)
        ok = match != -2  # matched to a box too sparse to train on: no target, and not a false box either
        pboxes, pnames, match = pboxes[ok], [n for n, o in zip(pnames, ok) if o], match[ok]
        ppriors = np.array([self.cfg.prior(n) for n in pnames]).reshape(-1, 3)
        psupers = np.array([self.cfg.super_category(n) for n in pnames], dtype=np.int64)
        return pboxes, ppriors, psupers, match

    def __getitem__(self, i: int):
        xyz, intensity, ring, boxes, priors, supers, pairs, names = self._raw(i)
        pboxes, ppriors, psupers, match = pairs
        if self.augment:
            tc = self.cfg.train
            rng = np.random.default_rng((tc.seed, self.epoch, i))
            yaw = rng.uniform(-np.pi, np.pi)
            c, s = np.cos(yaw), np.sin(yaw)
            shift = rng.uniform(-1, 1, 2) * tc.augment_shift
            flip = rng.random() < 0.5
            xyz = xyz.astype(np.float64)
            boxes, pboxes = boxes.copy(), pboxes.copy()
            if flip:
                xyz[:, 1] *= -1
                for b in (boxes, pboxes):
                    b[:, 1] *= -1
                    b[:, 6] *= -1
            xyz[:, :2] = xyz[:, :2] @ np.array([[c, s], [-s, c]]) + shift
            for b in (boxes, pboxes):
                b[:, :2] = b[:, :2] @ np.array([[c, s], [-s, c]]) + shift
                b[:, 6] = wrap_angle(b[:, 6] + yaw)
            if tc.point_dropout > 0 or tc.beam_dropout > 0 or tc.range_thinning > 0:
                thin_rng = np.random.default_rng((tc.seed, self.epoch, i, 1))
                keep = thin_points(xyz - np.r_[shift, 0.0], ring, tc, thin_rng)
                xyz, intensity = xyz[keep], None if intensity is None else intensity[keep]
        bev = bev_input(xyz, intensity, self.cfg.bev)
        pairs = (torch.from_numpy(pboxes).float(), torch.from_numpy(ppriors).float(), torch.from_numpy(psupers),
                 torch.from_numpy(match))
        return (torch.from_numpy(bev), torch.from_numpy(boxes).float(), torch.from_numpy(priors).float(),
                torch.from_numpy(supers), names, i, pairs, torch.from_numpy(np.asarray(xyz, dtype=np.float32)))
