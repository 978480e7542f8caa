"""Ground removal: road points fall inside every mask's lower edge and must not join an object.

The LiDAR frame is cut into BEV cells. A cell's ground candidate is its lowest return (the second lowest where it
has three or more, against stray returns below the road). Real roads slope, so a smooth surface (quadratic in x and
y) is fitted to the candidates by trimmed least squares, trimming mostly from above (objects stand on the road, not
under it). A cell keeps its candidate where it lies within ``max_step`` of the surface (kerbs, ramps) and takes the
surface elsewhere (the lowest return of its cell is a car's side or a roof). Then a cell takes a neighbour's ground
(3 x 3) that is more than ``underbody`` lower: below a car the lowest return is its underbody while the road beside
it is a cell away; a kerb (~0.15 m) is a smaller step and stays. Positions in cells without returns take the nearest
cell's ground within ``search_cells``, else the surface. Points less than ``clearance`` above their ground are
ground.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hqov3d.config import Settings, setting

_STRIDE = 1_000_003


@dataclass
class GroundConfig(Settings):
    """Ground model settings (metres, cells)."""

    cell: float = setting(2.0, gt=0.0)
    clearance: float = setting(0.25, ge=0.0)
    max_step: float = setting(0.4, ge=0.0)
    underbody: float = setting(0.2, ge=0.0)
    search_cells: int = setting(4, ge=0)
    surface_iterations: int = setting(6, ge=1)


def _keys(ij: np.ndarray) -> np.ndarray:
    return ij[:, 0] * _STRIDE + ij[:, 1]


class GroundModel:
    """Ground height over a BEV grid of the LiDAR frame.

    Attributes:
        surface: (6,) coefficients of ``z = c0 + c1 x + c2 y + c3 x^2 + c4 x y + c5 y^2``.
    """

    def __init__(self, surface: np.ndarray, cell_ij: np.ndarray, heights: np.ndarray, cfg: GroundConfig):
        self.surface = np.asarray(surface, dtype=np.float64)
        self.cfg = cfg
        keys = _keys(cell_ij.astype(np.int64))
        order = np.argsort(keys)
        self._keys, self._heights = keys[order], np.asarray(heights, dtype=np.float64)[order]

    def _lookup(self, ij: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Heights of cells (M, 2) and whether each exists."""
        if len(self._keys) == 0:
            return np.zeros(len(ij)), np.zeros(len(ij), bool)
        key = _keys(ij)
        pos = np.clip(np.searchsorted(self._keys, key), 0, len(self._keys) - 1)
        hit = self._keys[pos] == key
        return self._heights[pos], hit

    @classmethod
    def fit(cls, xyz: np.ndarray, cfg: GroundConfig | None = None) -> "GroundModel":
        """Fit to (N, 3) LiDAR points."""
        cfg = cfg or GroundConfig()
        pts = np.asarray(xyz, dtype=np.float64)
        ij = np.floor(pts[:, :2] / cfg.cell).astype(np.int64)
        key = _keys(ij)
        order = np.lexsort((pts[:, 2], key))
        sorted_key = key[order]
        start = np.flatnonzero(np.concatenate([[True], sorted_key[1:] != sorted_key[:-1]]))
        count = np.diff(np.append(start, len(order)))
        pick = start + np.where(count >= 3, 1, 0)  # second lowest where there are enough returns
        cand = pts[order[pick]]
        cell_ij = ij[order[start]]
        surface = _fit_surface(cand, cfg)
        smooth = _surface_z(surface, cand[:, :2])
        z = np.where(np.abs(cand[:, 2] - smooth) <= cfg.max_step, cand[:, 2], smooth)
        model = cls(surface, cell_ij, z, cfg)
        neighbour_min = z.copy()
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                h, hit = model._lookup(cell_ij + [di, dj])
                neighbour_min = np.where(hit, np.minimum(neighbour_min, h), neighbour_min)
        ground = np.where(z - neighbour_min > cfg.underbody, neighbour_min, z)
        return cls(surface, cell_ij, ground, cfg)

    def ground_z(self, xy: np.ndarray) -> np.ndarray:
        """(N,) ground height under (N, >=2) positions."""
        xy = np.asarray(xy, dtype=np.float64)
        out = _surface_z(self.surface, xy)
        if len(xy) == 0:
            return out
        ij = np.floor(xy[:, :2] / self.cfg.cell).astype(np.int64)
        h, found = self._lookup(ij)
        out = np.where(found, h, out)
        # Empty cells: the nearest ring of cells that has returns (lowest of that ring).
        for r in range(1, self.cfg.search_cells + 1):
            todo = np.flatnonzero(~found)
            if len(todo) == 0:
                break
            ring = [(di, dj) for di in range(-r, r + 1) for dj in range(-r, r + 1) if max(abs(di), abs(dj)) == r]
            best = np.full(len(todo), np.inf)
            for di, dj in ring:
                h, hit = self._lookup(ij[todo] + [di, dj])
                best = np.where(hit, np.minimum(best, h), best)
            got = np.isfinite(best)
            out[todo[got]] = best[got]
            found[todo[got]] = True
        return out

    def height(self, xyz: np.ndarray) -> np.ndarray:
        """(N,) height of (N, 3) points above the ground."""
        xyz = np.asarray(xyz)
        return xyz[:, 2] - self.ground_z(xyz[:, :2])

    def is_ground(self, xyz: np.ndarray) -> np.ndarray:
        """(N,) points within ``clearance`` of the ground (or below it)."""
        return self.height(xyz) < self.cfg.clearance


def _design(xy: np.ndarray) -> np.ndarray:
    x, y = xy[:, 0], xy[:, 1]
    return np.column_stack([np.ones(len(xy)), x, y, x * x, x * y, y * y])


def _surface_z(coef: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return _design(np.asarray(xy, dtype=np.float64)) @ coef


def _fit_surface(pts: np.ndarray, cfg: GroundConfig) -> np.ndarray:
    """Trimmed least-squares quadratic through (M, 3) cell candidates, trimming returns far above it."""
    coef = np.zeros(6)
    if len(pts) == 0:
        return coef
    # Start from the lower half: most cells that are not road lie above it.
    use = pts[:, 2] <= np.median(pts[:, 2])
    for _ in range(cfg.surface_iterations):
        if use.sum() < 6:
            coef = np.zeros(6)
            coef[0] = float(np.median(pts[:, 2]))
            return coef
        coef = np.linalg.lstsq(_design(pts[use, :2]), pts[use, 2], rcond=None)[0]
        resid = pts[:, 2] - _surface_z(coef, pts[:, :2])
        use = (resid < cfg.max_step) & (resid > -2 * cfg.max_step)
    return coef


def split_ground(xyz: np.ndarray, cfg: GroundConfig) -> tuple[GroundModel, np.ndarray]:
    """The ground model of a frame's (N, >=3) points and (N,) which of them are not ground (what every box
    generator and the tracker work on)."""
    ground = GroundModel.fit(xyz, cfg)
    return ground, ~ground.is_ground(xyz)
