"""DBSCAN for the Object Localizer. With ``min_samples = 1`` (the paper's setting) DBSCAN's clusters are exactly the
connected components of the eps-neighbourhood graph: :func:`eps_components` finds them on a voxel grid, numbered as
sklearn numbers its clusters, about 9x faster than sklearn's DBSCAN on dense KITTI masks (whose per-call overhead
dominated the localizer). Other settings use sklearn (imported only then).
"""
from __future__ import annotations

import numpy as np

#: Cell offsets (di, dj, dk) > 0 in lexicographic order within two cells: with cells of eps / sqrt(3) a point's
#: eps-ball reaches no further; each unordered pair of cells is visited once.
_HALF_OFFSETS = np.array([(a, b, c) for a in range(-2, 3) for b in range(-2, 3) for c in range(-2, 3)
                          if (a, b, c) > (0, 0, 0)], dtype=np.int64)
_PAIR_BLOCK = 1 << 18  # point pairs compared at once by the exact test


def _union_labels(m: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m,) connected components of the graph on ``m`` nodes with edges ``a[i] -- b[i]``: each node's label is the
    smallest node of its component (min-label hooking and pointer jumping)."""
    lab = np.arange(m)
    while len(a):
        la, lb = lab[a], lab[b]
        open_ = la != lb
        if not open_.any():
            break
        a, b, la, lb = a[open_], b[open_], la[open_], lb[open_]
        np.minimum.at(lab, np.maximum(la, lb), np.minimum(la, lb))  # hook the larger root under the smaller
        while True:
            nxt = lab[lab]
            if np.array_equal(nxt, lab):
                break
            lab = nxt
    return lab


def eps_components(points: np.ndarray, eps: float) -> np.ndarray | None:
    """(N,) labels of the connected components of (N, 3) points joined where ``|p - q|^2 <= eps^2`` (DBSCAN with
    min_samples 1, the distance computed as sklearn's kd-tree does), numbered by their first point as sklearn's
    DBSCAN numbers clusters; None when the grid would be too large to index (far-flung points): use DBSCAN.

    Points share a cell of side just under eps / sqrt(3) only when closer than eps, so a cell is connected. Two
    cells within two cells of each other are joined when their first points are within eps, then, where they are
    still apart, when any of their point pairs is (exact test); the few pairs that decide connectivity are all that
    is compared, not the millions of pairs within eps of a dense near car."""
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n <= 1:
        return np.zeros(n, dtype=np.int64)
    side = eps / np.sqrt(3.0) * (1 - 1e-9)  # the margin absorbs rounding in the cell of a point
    ij = np.floor((pts - pts.min(0)) / side)
    span = ij.max(0) + 5  # two cells of padding on either side, so offsets never wrap
    if not np.isfinite(span).all() or float(np.prod(span)) >= 2.0 ** 62:
        return None
    span = span.astype(np.int64)
    ij = ij.astype(np.int64) + 2
    key = (ij[:, 0] * span[1] + ij[:, 1]) * span[2] + ij[:, 2]
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    start = np.flatnonzero(np.concatenate([[True], sorted_key[1:] != sorted_key[:-1]]))
    count = np.diff(np.append(start, n))
    cell_key = sorted_key[start]
    m = len(start)
    cell_of = np.empty(n, dtype=np.int64)
    cell_of[order] = np.repeat(np.arange(m), count)
    offsets = (_HALF_OFFSETS[:, 0] * span[1] + _HALF_OFFSETS[:, 1]) * span[2] + _HALF_OFFSETS[:, 2]
    near_key = (cell_key[None, :] + offsets[:, None]).ravel()
    cells = int(np.prod(span))
    if cells <= max(1 << 16, 32 * len(near_key)):  # a dense table when it is not much larger than the look-ups
        table = np.full(cells, -1, dtype=np.int64)
        table[cell_key] = np.arange(m)
        near = table[near_key]
        hit = near >= 0
    else:
        near = np.minimum(np.searchsorted(cell_key, near_key), m - 1)
        hit = cell_key[near] == near_key
    a, b = np.tile(np.arange(m), len(offsets))[hit], near[hit]
    sp = pts[order]
    e2 = eps * eps

    def within(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        d = sp[i] - sp[j]
        return d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2] <= e2

    join = within(start[a], start[b])
    ea, eb = a[join], b[join]
    lab = _union_labels(m, ea, eb)
    apart = lab[a] != lab[b]
    if apart.any():
        a, b = a[apart], b[apart]
        # cells whose bounding boxes are farther apart than eps (by a margin far above rounding) stay apart
        cell_lo, cell_hi = np.minimum.reduceat(sp, start), np.maximum.reduceat(sp, start)
        box_gap = np.maximum(np.maximum(cell_lo[a] - cell_hi[b], cell_lo[b] - cell_hi[a]), 0.0)
        maybe = (box_gap * box_gap).sum(1) <= e2 * (1 + 1e-9)
        a, b = a[maybe], b[maybe]
        size = count[a] * count[b]
        ends = np.cumsum(size)
        joined = np.zeros(len(a), dtype=bool)
        lo = 0
        while lo < len(a):  # blocks of about _PAIR_BLOCK point pairs bound the memory
            hi = max(int(np.searchsorted(ends, ends[lo] - size[lo] + _PAIR_BLOCK, side="right")), lo + 1)
            sa, sb, nb, sz = start[a[lo:hi]], start[b[lo:hi]], count[b[lo:hi]], size[lo:hi]
            pair = np.repeat(np.arange(hi - lo), sz)
            local = np.arange(int(sz.sum())) - np.repeat(np.cumsum(sz) - sz, sz)
            close = within(sa[pair] + local // nb[pair], sb[pair] + local % nb[pair])
            joined[lo:hi] = np.bincount(pair[close], minlength=hi - lo) > 0
            lo = hi
        lab = _union_labels(m, np.concatenate([ea, a[joined]]), np.concatenate([eb, b[joined]]))
    # number components by their first point, as sklearn's DBSCAN does
    first = np.full(m, n, dtype=np.int64)
    np.minimum.at(first, lab, order[start])  # order[start[c]]: the first point of cell c (stable sort)
    roots = np.flatnonzero(first < n)
    rank = np.empty(m, dtype=np.int64)
    rank[roots[np.argsort(first[roots])]] = np.arange(len(roots))
    return rank[lab[cell_of]]


def cluster_labels(points: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """(N,) DBSCAN labels of (N, 3) points (-1: noise, only with min_samples > 1)."""
    if min_samples <= 1 and eps > 0 and np.ndim(points) == 2 and np.shape(points)[1] == 3:
        labels = eps_components(points, eps)
        if labels is not None:
            return labels
    import sklearn
    from sklearn.cluster import DBSCAN

    # Inputs are finite and parameters fixed: skip sklearn's per-call validation (most of its cost on the small
    # point sets of one mask), and use brute-force neighbours where that is cheaper than building a tree.
    with sklearn.config_context(skip_parameter_validation=True, assume_finite=True):
        return DBSCAN(eps=eps, min_samples=min_samples,
                      algorithm="brute" if len(points) <= 400 else "kd_tree").fit_predict(points)
