"""BEV input of the denoiser: a point cloud rasterised into height-slice occupancy and cell statistics.

Array layout ``(C, H, W)``: row = y cell, column = x cell, over ``[-extent, extent]^2`` of the LiDAR frame; channels are
``z_bins`` occupancy slices between ``z_min`` and ``z_max``, then log(1 + points), mean intensity in [0, 1] and the
highest point's height (scaled to [0, 1]). Intensity (``BevConfig.intensity``): ``auto`` divides by 255 where the
frame's values exceed 1.5 (nuScenes, Argoverse) and keeps KITTI's 0-1 reflectance; ``rank`` replaces each value by
its quantile in the frame, which means the same on any sensor whatever its scale or calibration; ``none`` leaves the
channel at 0. ``grid_sample`` coordinates of a LiDAR position are simply
``(x / extent, y / extent)``.
"""
from __future__ import annotations

import numpy as np

from hqov3d.denoiser.config import BevConfig


def bev_input(points: np.ndarray, intensity: np.ndarray | None, cfg: BevConfig) -> np.ndarray:
    """Rasterise (N, >=3) LiDAR points (and (N,) intensities) into a (C, H, W) float32 array."""
    n = cfg.size
    out = np.zeros((cfg.channels, n, n), dtype=np.float32)
    xyz = np.asarray(points)[:, :3]
    ix = np.floor((xyz[:, 0] + cfg.extent) / cfg.cell).astype(np.int64)
    iy = np.floor((xyz[:, 1] + cfg.extent) / cfg.cell).astype(np.int64)
    ok = (ix >= 0) & (ix < n) & (iy >= 0) & (iy < n)
    ix, iy, z = ix[ok], iy[ok], xyz[ok, 2]
    cell = iy * n + ix
    zb = np.floor((z - cfg.z_min) / (cfg.z_max - cfg.z_min) * cfg.z_bins).astype(np.int64)
    in_z = (zb >= 0) & (zb < cfg.z_bins)
    occupancy = out[: cfg.z_bins].reshape(cfg.z_bins, -1)
    occupancy[zb[in_z], cell[in_z]] = 1.0
    count = np.bincount(cell, minlength=n * n).astype(np.float32)
    out[cfg.z_bins] = np.log1p(count).reshape(n, n)
    if intensity is not None and len(intensity) and cfg.intensity != "none":
        inten = np.asarray(intensity, dtype=np.float64)
        if cfg.intensity == "rank":
            inten = intensity_quantiles(inten)[ok]
        else:
            inten = inten[ok]
            inten = inten / (255.0 if inten.max(initial=0.0) > 1.5 else 1.0)  # nuScenes 0-255, KITTI 0-1
        total = np.bincount(cell, weights=inten, minlength=n * n)
        out[cfg.z_bins + 1] = (total / np.maximum(count, 1)).reshape(n, n)
    top = np.full(n * n, -np.inf)
    np.maximum.at(top, cell, np.clip((z - cfg.z_min) / (cfg.z_max - cfg.z_min), 0.0, 1.0))
    out[cfg.z_bins + 2] = np.where(np.isfinite(top), top, 0.0).reshape(n, n)
    return out


def intensity_quantiles(intensity: np.ndarray) -> np.ndarray:
    """(N,) each value's quantile in [0, 1] among the (N,) values (ties share their mean rank)."""
    from scipy.stats import rankdata

    if len(intensity) < 2:
        return np.zeros(len(intensity))
    return (rankdata(intensity) - 1) / (len(intensity) - 1)


def frame_bev(frame, cfg: BevConfig) -> np.ndarray:
    """BEV input of a :class:`~hqov3d.data.frame.Frame`."""
    intensity = frame.channel("intensity") if "intensity" in frame.point_channels else None
    return bev_input(frame.xyz, intensity, cfg)
