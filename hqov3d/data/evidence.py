"""The typed parts of a proposal: where its box came from and what supports it.

A :class:`~hqov3d.data.records.Proposal` carries a :class:`View` (the 2D detection it was found from), an
:class:`Evidence` (what the box generator measured: the selector's scores, the localizer's clusters or Find n'
Propagate's frustum), a :class:`TrackInfo` once ``track`` has joined it to a track, and a :class:`Refinement` once
the ACA denoiser has refined it. Everything else is free-form ``diagnostics``, which no logic reads.

On disk the parts are one flat ``provenance`` object (the record format of every earlier version, so old run
folders read as they are): each part writes its own keys (:meth:`Part.to_json`) and reads them back
(:meth:`Part.from_json`); a key no part knows stays a diagnostic. One overlap is inherited from that format: a
tracked box that was reselected on its track's points stores the reselection's ``s_pts``, ``s_iou``, ``s_total`` and
``views`` under the evidence's keys, so after ``track`` those four are the track's (:class:`TrackInfo`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

P = TypeVar("P", bound="Part")


class Part:
    """A typed group of provenance keys: its fields are the keys; None means absent (not written)."""

    def to_json(self) -> dict[str, Any]:
        """The part's keys (fields that are not None), in field order."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_json(cls: type[P], data: dict[str, Any]) -> P | None:
        """The part from a flat provenance object; None when none of its keys is there."""
        found = {k: data[k] for k in cls.keys() if k in data}
        return cls(**found) if found else None


@dataclass
class View(Part):
    """The 2D detection a proposal was found from (for a box fused from several cameras: its best view).

    Attributes:
        camera: camera name; box2d: (4,) ``[x1, y1, x2, y2]`` pixels; score_2d: the detector's score (1 for
        GT2D); label: the detector's label text; gt_index: the ground-truth box a GT2D detection was made from.
    """

    camera: str | None = None
    box2d: list[float] | None = None
    score_2d: float | None = None
    label: str | None = None
    gt_index: int | None = None


@dataclass
class ClusterEvidence(Part):
    """IMCV's Object Localizer for the winning seed: ``s_geo`` (its clusters' share of the geometry score),
    ``s_iou_fit`` (projected IoU of the merged cluster's fitted box), points in the mask, clusters found and
    merged, points of the merged cluster, the seed rank it grew from."""

    s_geo: float | None = None
    s_iou_fit: float | None = None
    points_in_mask: int | None = None
    clusters: int | None = None
    merged_clusters: int | None = None
    cluster_points: int | None = None
    seed: int | None = None


@dataclass
class FrustumEvidence(Part):
    """Find n' Propagate's search: its score (``s_pts + s_iou``), the LiDAR points in the 2D box, those in the
    chosen candidate (the official seeker) and the (near, far) search depths."""

    score_fnp: float | None = None
    points_in_2d_box: int | None = None
    points_in_candidate: int | None = None
    depth_range: list[float] | None = None


@dataclass
class Evidence(Part):
    """What supports a box, as its generator measured it.

    Attributes:
        s_pts: point coverage; s_iou: projected IoU with the 2D box(es); s_total: the selector's score
            (``alpha * s_pts + (1 - alpha) * s_iou``); candidates: boxes the search rated; fit_gain: what the
            continuous fit added to its objective; fit_rejected: the fit was undone (it failed the IoU test).
        views: how many camera views of the object were joined; cameras: their cameras (a fused box).
        points_in_box: non-ground LiDAR points inside the box; range_m: its BEV distance from the LiDAR.
        cluster: IMCV's localizer; frustum: Find n' Propagate's search.
    """

    s_pts: float | None = None
    s_iou: float | None = None
    s_total: float | None = None
    candidates: int | None = None
    fit_gain: float | None = None
    fit_rejected: bool | None = None
    views: int | None = None
    cameras: list[str] | None = None
    points_in_box: int | None = None
    range_m: float | None = None
    cluster: ClusterEvidence | None = None
    frustum: FrustumEvidence | None = None

    _OWN: ClassVar[tuple[str, ...]] = ("s_pts", "s_iou", "s_total", "candidates", "fit_gain", "fit_rejected",
                                       "views", "cameras", "points_in_box", "range_m")

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        return cls._OWN + ClusterEvidence.keys() + FrustumEvidence.keys()

    def to_json(self) -> dict[str, Any]:
        out = {**(self.cluster.to_json() if self.cluster else {}), **(self.frustum.to_json() if self.frustum else {})}
        out.update({k: getattr(self, k) for k in self._OWN if getattr(self, k) is not None})
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Evidence | None:
        own = {k: data[k] for k in cls._OWN if k in data}
        cluster, frustum = ClusterEvidence.from_json(data), FrustumEvidence.from_json(data)
        if not own and cluster is None and frustum is None:
            return None
        return cls(**own, cluster=cluster, frustum=frustum)


@dataclass
class TrackInfo(Part):
    """A box's track (``hqov3d track``).

    Attributes:
        track_id: ``<sequence>:<n>`` (None: no confirmed track; the detection kept its own box).
        track_frames: detections in the track; track_moving / track_speed: its motion (m/s).
        points_accumulated / frames_with_points: the returns of all its frames the reselection saw.
        reselected: whether the box was reselected on them; then s_pts, s_iou, s_total, views are the
            reselection's scores (stored under the evidence's keys, see the module docstring).
        box_frame / score_frame: the frame's own box and score before tracking; track_agreement: their BEV IoU
            with the track's box; kept_frame_box: the frame kept its own box (``keep_dense``).
        velocity: (vx, vy) global m/s; gap_filled: a box interpolated into a frame the track was missed in.
    """

    track_id: str | int | None = None
    track_frames: int | None = None
    track_moving: bool | None = None
    track_speed: float | None = None
    points_accumulated: int | None = None
    frames_with_points: int | None = None
    reselected: bool | None = None
    s_pts: float | None = None
    s_iou: float | None = None
    s_total: float | None = None
    views: int | None = None
    box_frame: list[float] | None = None
    score_frame: float | None = None
    track_agreement: float | None = None
    kept_frame_box: bool | None = None
    velocity: list[float] | None = None
    gap_filled: bool | None = None

    _RESELECTION: ClassVar[tuple[str, ...]] = ("s_pts", "s_iou", "s_total", "views")

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        return tuple(k for k in super().keys() if k not in cls._RESELECTION)

    def to_json(self) -> dict[str, Any]:
        out = super().to_json()
        if not self.reselected:
            for k in self._RESELECTION:
                out.pop(k, None)
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> TrackInfo | None:
        found = {k: data[k] for k in cls.keys() if k in data}
        if not found:
            return None
        if found.get("reselected"):
            found.update({k: data[k] for k in cls._RESELECTION if k in data})
        return cls(**found)

    def reselection(self) -> dict[str, Any]:
        """The reselection's scores (empty unless :attr:`reselected`)."""
        return {k: getattr(self, k) for k in self._RESELECTION if self.reselected and getattr(self, k) is not None}


@dataclass
class Refinement(Part):
    """The ACA denoiser's step: the box and score before it, its predicted IoU, whether it changed the box."""

    box_before: list[float] | None = None
    score_before: float | None = None
    iou_pred: float | None = None
    refined: bool | None = None


#: Every key a part knows (what is not among them is a diagnostic).
PART_KEYS = frozenset(View.keys() + Evidence.keys() + TrackInfo.keys() + TrackInfo._RESELECTION + Refinement.keys())
