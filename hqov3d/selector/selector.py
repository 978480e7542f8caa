"""Proposal Selector.

Candidates: ``N_b`` standard sizes (the class prior times ``size_scales``) x ``N_theta`` yaws evenly over [0, pi)
(a box and its half-turn are the same solid), plus the fitted box's own yaw. Each candidate's centre is adjusted to
the cluster's point boundary: along each of its axes, where the box is longer than the points' extent, the face on
the sensor's side goes onto the nearest points and the box extends away from the sensor (LiDAR sees an object's
near surface, the rest hides behind it). Real surfaces sit a little inside their boxes (a pedestrian's torso, a
car's hood behind its bumper), so each such candidate also comes with its near face ``face_offsets`` metres in
front of the nearest points, and the scores choose. (Projected IoU cannot tell a far box from a slightly nearer one,
so the offsets stay small.) Where the box is not longer than the points, it is centred on them. The bottom sits on
the ground model.

Score (paper eq. 6): ``S_total = alpha_pts * S_pts + (1 - alpha_pts) * S_IoU`` with ``S_pts`` the share of the
cluster's points inside the candidate (within ``points_margin``) and ``S_IoU`` the IoU of its projection with the
2D box. The highest total wins. An object seen by several cameras is selected once from the union of its views'
clusters, with ``S_IoU`` averaged over the views (each against its own 2D box).

``S_pts`` is scored on an even subsample of at most ``max_points`` of the cluster's points (each standing for the
ones it replaces): on dense near cars the share barely moves and the cost drops.

With ``refine`` (default) the lattice's best candidates seed a continuous fit (:mod:`hqov3d.selector.continuous`)
whose objective adds the fit of the visible faces (and, optionally, free space); :func:`refine_selection` runs it,
so a caller that selects among several clusters fits only the winner, and :func:`refine_selections` fits a frame's
objects in one vectorised search.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from hqov3d.config import Settings, setting
from hqov3d.data.evidence import Evidence
from hqov3d.errors import ConfigError
from hqov3d.geometry.boxes import as_boxes, box_frame_xy, points_in_boxes_batched, wrap_angle
from hqov3d.geometry.camera import Camera
from hqov3d.localizer.ground import GroundModel
from hqov3d.selector.continuous import ContinuousFitConfig, FitProblem, fit_many, padded_length, subsample


@dataclass
class SelectorConfig(Settings):
    """Selector settings; ``alpha_pts`` weighs coverage against projected IoU (alpha_IoU = 1 - alpha_pts)."""

    size_scales: tuple[float, ...] = setting((0.9, 1.0, 1.1), gt=0.0)
    num_yaws: int = setting(24, ge=0)
    face_offsets: tuple[float, ...] = setting((0.0, 0.15, 0.3), ge=0.0)
    alpha_pts: float = setting(0.5, ge=0.0, le=1.0)
    include_fitted_yaw: bool = True
    points_margin: float = setting(0.05, ge=0.0)
    min_iou: float = setting(0.3, ge=0.0, le=1.0)  # a winner projecting worse onto its 2D box is not the object
    enabled: bool = True  # False: keep the localizer's fitted box (the "without selector" ablation)
    max_points: int = setting(64, ge=1)  # coverage is scored on at most this many of a cluster's points
    refine: bool = True  # the continuous fit after the lattice (False: the lattice's best, the paper's selector)
    # A cluster of at most coarse_points returns gets a coarse lattice: coarse_yaws yaws, the prior's own size only
    # (0: off, the default: on the real nuScenes keyframe it cost 0.08-0.13 BEV IoU, BENCHMARKS.md)
    coarse_points: int = setting(0, ge=0)
    coarse_yaws: int = setting(8, ge=1)
    fit: ContinuousFitConfig = field(default_factory=ContinuousFitConfig)

    def check(self) -> None:
        if not self.size_scales or not self.face_offsets:
            raise ConfigError("size_scales and face_offsets must each hold at least one value")
        if self.num_yaws == 0 and not self.include_fitted_yaw:
            raise ConfigError("num_yaws = 0 needs include_fitted_yaw (no yaw to try otherwise)")


@dataclass
class Selection:
    """The selected box with its scores; ``starts``: (S, 7) the lattice's best candidates, best first (what the
    continuous fit starts from); ``fit_gain``: how much the fit raised its objective over the lattice's best (None
    before the fit)."""

    box: np.ndarray
    s_pts: float
    s_iou: float
    s_total: float
    candidates: int
    starts: np.ndarray | None = None
    fit_gain: float | None = None

    def evidence(self) -> Evidence:
        """The selection's scores as a proposal's evidence."""
        return Evidence(s_pts=self.s_pts, s_iou=self.s_iou, s_total=self.s_total, candidates=self.candidates,
                        fit_gain=self.fit_gain)


def candidate_boxes(points: np.ndarray, fitted: np.ndarray, prior: np.ndarray, sensor: np.ndarray,
                    ground: GroundModel, cfg: SelectorConfig) -> np.ndarray:
    """(K, 7) candidates for a cluster (N, 3) with fitted box (7,), prior (l, w, h) and sensor position (3,)."""
    return candidate_boxes_many([(points, fitted, prior)], sensor, ground, cfg)[0]


def candidate_boxes_many(clusters: list[tuple[np.ndarray, np.ndarray, np.ndarray]], sensor: np.ndarray,
                         ground: GroundModel, cfg: SelectorConfig) -> list[np.ndarray]:
    """:func:`candidate_boxes` of several (points, fitted, prior) clusters, computed together: clusters of similar
    size (and lattice) in one padded array, the ground under all of them in one lookup. Every number is computed
    element by element as for the cluster alone (padding repeats a cluster's first point, and extents are maxima
    and minima), so the candidates are the same."""
    if not clusters:
        return []
    groups: dict[tuple[bool, int], list[int]] = {}
    for i, (points, _, _) in enumerate(clusters):
        groups.setdefault((len(points) <= cfg.coarse_points, padded_length(len(points))), []).append(i)
    placed: list = [None] * len(clusters)
    for (coarse, size), members in groups.items():
        # a few returns cannot tell 24 yaws or 3 sizes apart
        own = dataclasses.replace(cfg, num_yaws=cfg.coarse_yaws, size_scales=(1.0,)) if coarse else cfg
        pts = np.stack([np.concatenate([clusters[i][0][:, :2], np.broadcast_to(
            clusters[i][0][:1, :2], (size - len(clusters[i][0]), 2))]) for i in members])
        parts = _candidate_xy(pts, np.stack([clusters[i][1] for i in members]),
                              np.stack([np.asarray(clusters[i][2], dtype=np.float64) for i in members]), sensor, own)
        for row, i in enumerate(members):
            placed[i] = tuple(part[row] for part in parts)
    xy = np.concatenate([np.stack([cx, cy], 1) for cx, cy, _, _ in placed])
    floor = np.split(ground.ground_z(xy), np.cumsum([len(cx) for cx, _, _, _ in placed])[:-1])
    return [np.column_stack([cx, cy, z + size[:, 2] / 2, size, wrap_angle(yaw)])
            for (cx, cy, size, yaw), z in zip(placed, floor)]


def _candidate_xy(points: np.ndarray, fitted: np.ndarray, prior: np.ndarray, sensor: np.ndarray,
                  cfg: SelectorConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For B clusters, (B, N, 2) points (padded), (B, 7) fitted boxes and (B, 3) priors: the candidates' (B, K)
    centres x and y, (B, K, 3) sizes and (B, K) yaws (see the module docstring)."""
    n = len(points)
    yaws = np.broadcast_to(np.arange(cfg.num_yaws) * (np.pi / max(cfg.num_yaws, 1)), (n, cfg.num_yaws))
    if cfg.include_fitted_yaw:  # 0 yaws: the fitted box's heading only
        yaws = np.concatenate([yaws, fitted[:, 6:7]], axis=1)
    sizes = np.asarray(cfg.size_scales)[None, :, None] * prior[:, None, :]  # (B, S, 3)
    offsets = np.asarray(cfg.face_offsets, dtype=np.float64)
    per_yaw = sizes.shape[1] * len(offsets)
    yaw = np.repeat(yaws, per_yaw, axis=1)
    size = np.tile(np.repeat(sizes, len(offsets), axis=1), (1, yaws.shape[1], 1))
    offset = np.tile(offsets, yaws.shape[1] * sizes.shape[1])
    c, s = np.cos(yaw), np.sin(yaw)
    # The points' extent and the sensor in each yaw's axes (B, Y, N) -> (B, Y), repeated to the (B, K) candidates.
    px, py = box_frame_xy(points[:, None, :, :], yaws[:, :, None])
    u_lo, u_hi, v_lo, v_hi = (np.repeat(a, per_yaw, axis=1) for a in (px.min(2), px.max(2), py.min(2), py.max(2)))
    sx, sy = box_frame_xy(np.asarray(sensor, dtype=np.float64)[None, :2], yaw)
    centre = []
    axes = ((u_lo, u_hi, sx, size[..., 0]), (v_lo, v_hi, sy, size[..., 1]))
    for lo, hi, sensor_coord, extent in axes:
        mid = (lo + hi) / 2
        longer = extent > hi - lo
        near_lo = np.abs(sensor_coord - lo) < np.abs(sensor_coord - hi)
        # Slide towards the sensor by the offset, but never so far that the far points leave the box.
        slide = np.minimum(offset, extent - (hi - lo))
        anchored = np.where(near_lo, lo - slide + extent / 2, hi + slide - extent / 2)
        centre.append(np.where(longer, anchored, mid))
    cu, cv = centre
    return cu * c - cv * s, cu * s + cv * c, size, yaw


@dataclass
class LatticeProblem:
    """One cluster to place on the lattice: (N, 3) ``points``, their (7,) ``fitted`` box, the ``views`` ((2D box
    (4,), camera) pairs) it was detected in and its (3,) class ``prior``."""

    points: np.ndarray
    fitted: np.ndarray
    views: list[tuple[np.ndarray, Camera]]
    prior: np.ndarray


def select(points: np.ndarray, fitted: np.ndarray, views: list[tuple[np.ndarray, Camera]], prior: np.ndarray,
           ground: GroundModel, cfg: SelectorConfig, refine: bool | None = None) -> Selection:
    """Pick the best candidate for one localized cluster (see module docstring).

    Args:
        points: (N, 3) cluster points; fitted: (7,) their fitted box.
        views: one or more (2D box (4,), camera) the object was detected in.
        prior: (3,) class size prior; ground: the frame's ground model.
        refine: run the continuous fit (default ``cfg.refine``).
    """
    sel = select_many([LatticeProblem(points, fitted, views, prior)], ground, cfg)[0]
    if cfg.refine if refine is None else refine:
        sel = refine_selection(points, sel, views, prior, ground, cfg)
    return sel


def select_many(problems: list[LatticeProblem], ground: GroundModel, cfg: SelectorConfig) -> list[Selection]:
    """The lattice's best candidate (no continuous fit) of each problem, all scored together: each camera projects
    the candidates of every problem it sees in one call. Every number is computed as for the problem alone, so
    the selections do not depend on which problems share the batch."""
    sensor = np.zeros(3)  # the points are LiDAR returns: their visible side faces the LiDAR
    cands = candidate_boxes_many([(p.points, p.fitted, p.prior) for p in problems], sensor, ground, cfg)
    out = []
    for cand, (s_pts, s_iou, total) in zip(cands, rate_many([p.points for p in problems], cands,
                                                            [p.views for p in problems], cfg)):
        order = np.argsort(-total, kind="stable")
        k = int(order[0])
        out.append(Selection(cand[k], float(s_pts[k]), float(s_iou[k]), float(total[k]), len(cand),
                             starts=cand[order[: cfg.fit.starts]]))
    return out


def rate_boxes(points: np.ndarray, boxes: np.ndarray, views: list[tuple[np.ndarray, Camera]], cfg: SelectorConfig
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """S_pts, S_IoU (mean over the views) and S_total, each (K,), of (K, 7) boxes for (N, 3) cluster points."""
    return rate_many([points], [boxes], [views], cfg)[0]


def rate_many(points: list[np.ndarray], boxes: list[np.ndarray], views: list[list[tuple[np.ndarray, Camera]]],
              cfg: SelectorConfig) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """:func:`rate_boxes` of several problems: ``points[i]`` (N_i, 3), ``boxes[i]`` (K_i, 7), ``views[i]``."""
    # A dense cluster's coverage from an even subsample of it: the share barely moves, the cost drops
    subsamples = [subsample(np.asarray(pts, dtype=np.float64), cfg.max_points) for pts in points]
    inside = _points_in_boxes_padded([scored for scored, _ in subsamples], boxes, cfg.points_margin)
    s_pts = [inside[i][: len(scored)].T.astype(np.float64) @ weights for i, (scored, weights) in enumerate(subsamples)]
    # Every camera scores all the boxes it sees at once; per_view[i][v] is problem i's IoU in its view v.
    per_view: list[list[np.ndarray]] = [[np.zeros(0)] * len(v) for v in views]
    by_camera: dict[int, tuple[Camera, list[tuple[int, int]]]] = {}
    for i, problem_views in enumerate(views):
        for v, (_, camera) in enumerate(problem_views):
            by_camera.setdefault(id(camera), (camera, []))[1].append((i, v))
    for camera, seen in by_camera.values():
        stacked = np.concatenate([boxes[i] for i, _ in seen])
        box2d = np.concatenate([np.broadcast_to(np.asarray(views[i][v][0], dtype=np.float64).reshape(1, 4),
                                                (len(boxes[i]), 4)) for i, v in seen])
        iou = camera.projected_iou(stacked, box2d)
        start = 0
        for i, v in seen:
            per_view[i][v] = iou[start:start + len(boxes[i])]
            start += len(boxes[i])
    out = []
    for pts_share, cand, ious in zip(s_pts, boxes, per_view):
        s_iou = np.zeros(len(cand))
        for iou in ious:  # summed in the views' order, as one problem alone sums them
            s_iou += iou
        s_iou /= len(ious)
        out.append((pts_share, s_iou, cfg.alpha_pts * pts_share + (1 - cfg.alpha_pts) * s_iou))
    return out


def _points_in_boxes_padded(points: list[np.ndarray], boxes: list[np.ndarray], margin: float) -> list[np.ndarray]:
    """:func:`hqov3d.geometry.boxes.points_in_boxes` of each (N_i, 3) points and (K_i, 7) boxes, (N_i', K_i) each
    (rows past N_i are padding): problems with the same K and padded length share one
    :func:`hqov3d.geometry.boxes.points_in_boxes_batched` call, so every answer is the same as the problem's alone."""
    out: list[np.ndarray] = [np.zeros((0, 0), bool)] * len(points)
    groups: dict[tuple[int, int], list[int]] = {}
    for i, (pts, cand) in enumerate(zip(points, boxes)):
        groups.setdefault((len(cand), padded_length(len(pts))), []).append(i)
    for (_, n), members in groups.items():
        xyz = np.zeros((len(members), n, 3))
        for row, i in enumerate(members):
            xyz[row, : len(points[i])] = points[i]
        inside = points_in_boxes_batched(xyz, np.stack([as_boxes(boxes[i]) for i in members]), margin)
        for row, i in enumerate(members):
            out[i] = inside[row]
    return out


def refine_selection(points: np.ndarray, sel: Selection, views: list[tuple[np.ndarray, Camera]], prior: np.ndarray,
                     ground: GroundModel, cfg: SelectorConfig, context: np.ndarray | None = None) -> Selection:
    """The continuous fit (:mod:`hqov3d.selector.continuous`) from ``sel.starts`` for (N, 3) cluster points and
    (C, 3) ``context`` points (the other returns in the view); S_total of the result is the selector's
    ``alpha_pts * S_pts + (1 - alpha_pts) * S_IoU`` of the fitted box."""
    return refine_selections([fit_problem(points, sel, views, prior, context)], [sel], ground, cfg)[0]


def refine_selections(problems: list[FitProblem], selections: list[Selection], ground: GroundModel,
                      cfg: SelectorConfig) -> list[Selection]:
    """:func:`refine_selection` for several objects of one frame in one vectorised search
    (:func:`hqov3d.selector.continuous.fit_many`); ``problems[i].starts`` come from ``selections[i]``."""
    fits = fit_many(problems, ground, cfg.alpha_pts, cfg.points_margin, cfg.fit)
    out = []
    for fit, sel, prob in zip(fits, selections, problems):
        total = cfg.alpha_pts * fit.s_pts + (1 - cfg.alpha_pts) * fit.s_iou
        out.append(Selection(fit.box, fit.s_pts, fit.s_iou, total, sel.candidates, prob.starts,
                             fit_gain=fit.objective - fit.start_objective))
    return out


def fit_problem(points: np.ndarray, sel: Selection, views: list[tuple[np.ndarray, Camera]], prior: np.ndarray,
                context: np.ndarray | None = None, size_range: tuple[float, float] | None = None) -> FitProblem:
    """What :func:`refine_selections` needs to fit a lattice selection ``sel`` of (N, 3) cluster points
    (``size_range``: its own size factors, None: the config's)."""
    return FitProblem(points, _starts_of(sel), views, prior, context, size_range)


def _starts_of(sel: Selection) -> np.ndarray:
    return sel.starts if sel.starts is not None else sel.box[None]
