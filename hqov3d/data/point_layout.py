"""Is a raw float32 point file what the loader expects? Sniffing, value plausibility and bounded coordinates.

A raw ``.bin`` point file has no header: read with the wrong number of float32 features per point (a KITTI
``x, y, z, reflectance`` scan as nuScenes' five, or the reverse) it still parses whenever the size divides, and
every "point" is then a mix of coordinates and attributes. The checks here catch that from the values:

* an intensity column (the 4th) holds no negative values, a ring column (the 5th) small whole numbers; read
  with the wrong feature count, those columns get coordinates (negative for roughly half the points);
* no real point lies beyond ``MAX_POINT_RANGE_M`` on any axis; a file of another number type (float64, int16)
  read as float32 puts many points there;
* a scan is stored in firing order, so consecutive points are near each other: only the right feature count
  keeps them so. That ranks the feature counts that fit, for the error message.

A file that starts like an image, an archive or text is refused before any of this.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

#: No LiDAR measures further than this on any axis (m): a point beyond it is bad input, like a NaN.
MAX_POINT_RANGE_M = 1000.0
#: Share of points a value check may fail before the file's layout is taken to be wrong (real scans: 0).
MAX_IMPLAUSIBLE_SHARE = 0.05
#: Largest value of a ring (laser index) column.
MAX_RING = 1023
#: Feature counts tried when the expected one does not fit.
CANDIDATE_FEATURES = range(3, 9)
LAYOUT_NAMES = {3: "x, y, z", 4: "x, y, z, intensity (KITTI layout)",
                5: "x, y, z, intensity, ring (nuScenes layout)"}
_MAGIC = ((b"\x89PNG\r\n\x1a\n", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"), (b"GIF8", "a GIF image"),
          (b"\x93NUMPY", "a NumPy .npy file"), (b"PK\x03\x04", "a zip archive (.npz?)"),
          (b"\x1f\x8b", "a gzip file"), (b"ply\n", "a PLY file"), (b"ply\r\n", "a PLY file"),
          (b"# .PCD", "an ASCII-header PCD file"), (b"VERSION", "an ASCII-header PCD file"))
_TEXT = frozenset(range(32, 127)) | {9, 10, 13}


def sniff_not_points(path: Path) -> str | None:
    """What a file is if its first bytes show it is no raw float32 point file (an image, text...), else None."""
    with open(path, "rb") as f:
        head = f.read(512)
    for magic, what in _MAGIC:
        if head.startswith(magic):
            return what
    if len(head) >= 16 and all(b in _TEXT for b in head):
        preview = head[:40].decode("ascii").splitlines()[0] if head[:40].strip() else ""
        return f"a text file (it starts with {preview!r})"
    return None


def finite_rows(points: np.ndarray) -> np.ndarray:
    """(N,) bool: rows of (N, C) ``points`` without NaN/inf (column by column: ``all(axis=1)`` is slow on short
    rows, and a real file takes the fast path)."""
    finite = np.isfinite(points)
    if finite.all():
        return np.ones(len(points), dtype=bool)
    out = finite[:, 0].copy()
    for j in range(1, points.shape[1]):
        out &= finite[:, j]
    return out


def beyond_range(points: np.ndarray) -> np.ndarray:
    """(N,) bool: rows with |x|, |y| or |z| over ``MAX_POINT_RANGE_M`` (NaN rows are not)."""
    with np.errstate(invalid="ignore"):
        if not np.nanmax(np.abs(points[:, :3]), initial=0.0) > MAX_POINT_RANGE_M:
            return np.zeros(len(points), dtype=bool)
        return ((np.abs(points[:, 0]) > MAX_POINT_RANGE_M) | (np.abs(points[:, 1]) > MAX_POINT_RANGE_M)
                | (np.abs(points[:, 2]) > MAX_POINT_RANGE_M))


def implausible(points: np.ndarray) -> list[str]:
    """Why (N, C) points do not look like a LiDAR scan in the x, y, z[, intensity[, ring]] layout; [] if they do."""
    finite = finite_rows(points)
    good = points if finite.all() else points[finite]
    if len(good) == 0:
        return []  # nothing to judge from: the NaN/inf check reports it
    out = []
    far = float(beyond_range(good).mean())
    if far > MAX_IMPLAUSIBLE_SHARE:
        out.append(f"{far:.0%} of the points lie beyond {MAX_POINT_RANGE_M:g} m")
    if points.shape[1] >= 4:
        negative = float((good[:, 3] < 0).mean())
        if negative > MAX_IMPLAUSIBLE_SHARE:
            out.append(f"intensity (feature 4) is negative for {negative:.0%} of the points")
    if points.shape[1] >= 5:
        ring = good[:, 4]
        odd = float(((ring != np.round(ring)) | (ring < 0) | (ring > MAX_RING)).mean())
        if odd > MAX_IMPLAUSIBLE_SHARE:
            out.append(f"ring (feature 5) is not a whole number in 0-{MAX_RING} for {odd:.0%} of the points")
    return out


def scan_order_ratio(points: np.ndarray, rows: int = 20000) -> float:
    """Median gap between consecutive points over the median gap between random pairs (first ``rows`` points).

    Well below 1 for a scan read with the right feature count (0.003-0.05 on real KITTI and nuScenes files),
    near 1 for a wrong one (or a cloud stored in random order).
    """
    xyz = points[:rows, :3].astype(np.float64)
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if len(xyz) < 10:
        return 1.0
    step = np.median(np.linalg.norm(np.diff(xyz, axis=0), axis=1))
    spread = np.median(np.linalg.norm(xyz - xyz[np.random.default_rng(0).permutation(len(xyz))], axis=1))
    return float(step / spread) if spread > 0 else 1.0


def fitting_features(flat: np.ndarray, exclude: int) -> list[int]:
    """Float32 feature counts other than ``exclude`` that read ``flat`` (all the file's values) plausibly, best
    first: plausible values and scan order; plausible values only where no count keeps the scan order."""
    plausible = [c for c in CANDIDATE_FEATURES if c != exclude and len(flat) % c == 0
                 and not implausible(flat.reshape(-1, c))]
    ratios = {c: scan_order_ratio(flat.reshape(-1, c)) for c in plausible}
    ordered = sorted((c for c in plausible if ratios[c] < 0.3), key=ratios.get)
    return ordered[:1] or plausible


def layout_hint(flat: np.ndarray, exclude: int) -> str:
    """A sentence on which feature count fits the file's values (for error messages)."""
    fits = fitting_features(flat, exclude)
    if not fits:
        return (f"no float32 feature count from {CANDIDATE_FEATURES.start} to {CANDIDATE_FEATURES.stop - 1} gives "
                "plausible points (another number type, or not a point file?)")
    return "it reads plausibly as " + " or ".join(
        f"{c} features per point ({LAYOUT_NAMES.get(c, f'x, y, z and {c - 3} more')})" for c in fits)
