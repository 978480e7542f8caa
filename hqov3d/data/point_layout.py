"""Is a raw float32 point file what the loader expects? Sniffing, value plausibility and bounded coordinates.

A raw ``.bin`` point file has no header: read with the wrong number of float32 features per point (a KITTI
``x, y, z, reflectance`` scan as nuScenes' five, or the reverse) it still parses whenever the size divides, and
every "point" is then a mix of coordinates and attributes. The checks here catch that from the values, knowing
the channel names the loader expects (``channels``; the first three are always x, y, z):

* an ``intensity`` / ``reflectance`` column holds no negative values, a ``ring`` column (a laser index) small
  whole numbers; read with the wrong feature count, those columns get coordinates (negative for roughly half the
  points). Any other column (a time lag, Waymo's elongation, an unnamed one) is a free float. Without names the
  4th column is taken for intensity (KITTI, nuScenes, Waymo and merged sweeps all put it there), later ones free;
* no real point lies beyond ``MAX_POINT_RANGE_M`` on any axis; a file of another number type (float64, int16)
  read as float32 puts many points there;
* a scan is stored in firing order, so consecutive points are near each other: only the right feature count
  keeps them so. That ranks the feature counts that fit, for the error message.

A file that starts with an image's, an archive's or a NumPy file's full header, or is text, is refused before any
of this. Headers are matched in full (PNG's 8 bytes, gzip's ``1f 8b 08`` and a valid flags byte...): a short
signature such as gzip's 2 bytes is also the start of ~1 in 65,536 real scans (x[0] = 8.346465 is ``1f 8b 05 41``).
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
#: Channels checked for sign, and the laser-index channel checked for whole numbers.
INTENSITY_CHANNELS = frozenset({"intensity", "reflectance"})
RING_CHANNEL = "ring"
#: Full headers only (see the module docstring); gzip's is checked by ``_is_gzip``.
_MAGIC = ((b"\x89PNG\r\n\x1a\n", "a PNG image"), (b"GIF87a", "a GIF image"),
          (b"GIF89a", "a GIF image"), (b"\x93NUMPY", "a NumPy .npy file"), (b"PK\x03\x04", "a zip archive (.npz?)"),
          (b"ply\n", "a PLY file"), (b"ply\r\n", "a PLY file"),
          (b"# .PCD", "an ASCII-header PCD file"), (b"VERSION", "an ASCII-header PCD file"))
_TEXT = frozenset(range(32, 127)) | {9, 10, 13}


def sniff_not_points(path: Path) -> str | None:
    """What a file is if its first bytes show it is no raw float32 point file (an image, text...), else None."""
    with open(path, "rb") as f:
        head = f.read(512)
    for magic, what in _MAGIC:
        if head.startswith(magic):
            return what
    if _is_gzip(head):
        return "a gzip file"
    if head[:3] == b"\xff\xd8\xff" and len(head) > 3 and 0xC4 <= head[3] <= 0xFE:
        return "a JPEG image"  # start of image, then a marker (as float32: |x| > 1000 m, never a real point)
    if len(head) >= 16 and all(b in _TEXT for b in head):
        preview = head[:40].decode("ascii").splitlines()[0] if head[:40].strip() else ""
        return f"a text file (it starts with {preview!r})"
    return None


def _is_gzip(head: bytes) -> bool:
    """RFC 1952: ID1 ID2 = 1f 8b, compression method 8 (deflate), reserved flag bits 5-7 clear."""
    return len(head) >= 10 and head[:3] == b"\x1f\x8b\x08" and head[3] <= 0x1F


def guessed_channels(num: int) -> tuple[str, ...]:
    """Channel names assumed for ``num`` features when the caller names none: x, y, z, intensity, then unknown."""
    return ("x", "y", "z", "intensity", *(f"c{i}" for i in range(4, num)))[:num]


def check_channels(channels, num: int) -> tuple[str, ...]:
    """``channels`` as a tuple (``guessed_channels`` if None), checked against the feature count.

    Raises:
        ValueError: not ``num`` names, or the first three are not x, y, z.
    """
    names = guessed_channels(num) if channels is None else tuple(str(c) for c in channels)
    if len(names) != num or names[:3] != ("x", "y", "z")[:num]:
        raise ValueError(f"channels must be {num} names starting with x, y, z; got {names}")
    return names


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


def implausible(points: np.ndarray, channels=None) -> list[str]:
    """Why (N, C) points do not look like a LiDAR scan with these C ``channels`` (names; default
    ``guessed_channels``); [] if they do. Only x, y, z, intensity/reflectance and ring are checked."""
    names = check_channels(channels, points.shape[1])
    finite = finite_rows(points)
    good = points if finite.all() else points[finite]
    if len(good) == 0:
        return []  # nothing to judge from: the NaN/inf check reports it
    out = []
    far = float(beyond_range(good).mean())
    if far > MAX_IMPLAUSIBLE_SHARE:
        out.append(f"{far:.0%} of the points lie beyond {MAX_POINT_RANGE_M:g} m")
    for j, name in enumerate(names):
        if name in INTENSITY_CHANNELS:
            negative = float((good[:, j] < 0).mean())
            if negative > MAX_IMPLAUSIBLE_SHARE:
                out.append(f"{name} (feature {j + 1}) is negative for {negative:.0%} of the points")
        elif name == RING_CHANNEL and not _ring_like(good[:, j]):
            odd = float(_not_ring(good[:, j]).mean())
            out.append(f"ring (feature {j + 1}) is not a whole number in 0-{MAX_RING} for {odd:.0%} of the points")
    return out


def _not_ring(values: np.ndarray) -> np.ndarray:
    return (values != np.round(values)) | (values < 0) | (values > MAX_RING)


def _ring_like(values: np.ndarray) -> bool:
    return float(_not_ring(values).mean()) <= MAX_IMPLAUSIBLE_SHARE if len(values) else True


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
    return "it reads plausibly as " + " or ".join(f"{c} features per point ({_layout_name(flat, c)})" for c in fits)


def _layout_name(flat: np.ndarray, c: int) -> str:
    """How ``c`` features per point read: nuScenes' layout only where the 5th feature looks like a ring index."""
    if c == 5 and not _ring_like(flat[4::5][np.isfinite(flat[4::5])]):
        return "x, y, z, intensity and 1 more"
    return LAYOUT_NAMES.get(c, f"x, y, z, intensity and {c - 4} more")
