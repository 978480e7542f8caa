"""Low-level readers shared by the loaders: point files, restricted pickles, image headers, recorded paths."""
from __future__ import annotations

import json
import logging
import pickle
import re
from pathlib import Path

import numpy as np

from hqov3d.data.point_layout import (
    MAX_POINT_RANGE_M,
    beyond_range,
    check_channels,
    finite_rows,
    implausible,
    layout_hint,
    sniff_not_points,
)
from hqov3d.errors import DataError

log = logging.getLogger(__name__)

#: Largest image side (px) a header, a mask or a detections file may declare: anything beyond is corrupt data.
MAX_IMAGE_SIDE = 20000

# Globals a pickle of numpy arrays and builtin containers needs; anything else (os.system, eval,
# subprocess, arbitrary classes) is refused before it can be called.
_SAFE_GLOBALS = {
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "scalar"),
    ("_codecs", "encode"),
    ("collections", "OrderedDict"), ("collections", "defaultdict"),
}
_SAFE_BUILTINS = {"set", "frozenset", "slice", "range", "complex", "bytearray", "dict", "list", "tuple",
                  "int", "float", "str", "bytes", "bool"}


class UnsafePickleError(pickle.UnpicklingError):
    """A pickle referenced a global outside the allowed numpy/builtin set."""


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _SAFE_GLOBALS or (module == "builtins" and name in _SAFE_BUILTINS):
            if module.startswith("numpy._core"):
                module = module.replace("numpy._core", "numpy.core")  # pickles written by numpy 2
            return super().find_class(module, name)
        if module == "numpy" and hasattr(np, name) and isinstance(getattr(np, name), type) \
                and issubclass(getattr(np, name), np.generic):
            return getattr(np, name)  # numpy scalar types such as numpy.float64
        raise UnsafePickleError(f"refusing to load {module}.{name}: only numpy arrays and builtin "
                                     "containers are allowed in info files")


def is_ascii_number(text: str) -> bool:
    """Whether ``text`` is a non-negative integer in ASCII digits: ``str.isdigit`` also accepts '٣' and '²', which
    ``int()`` reads as 3 or refuses, so a file named with them must not become a frame number."""
    return re.fullmatch(r"[0-9]+", text) is not None


def read_text(path: str | Path, what: str = "file", frame: str | None = None) -> str:
    """A text file's content as UTF-8.

    Raises:
        DataError: missing or unreadable, or not UTF-8 (naming the byte), naming the file (and ``frame``).
    """
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise DataError(f"cannot read the {what}: {exc.strerror or exc}", path, frame) from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DataError(f"the {what} is not UTF-8 text (byte {exc.start}: {raw[exc.start:exc.start + 1]!r})",
                        path, frame) from None


def parse_json(text: str, source: str | Path, what: str = "JSON file", frame: str | None = None):
    """Decoded JSON text; nesting deeper than Python's recursion limit is bad input like any other.

    Raises:
        DataError: not JSON, or nested too deeply, naming ``source`` (and ``frame``).
    """
    try:
        return json.loads(text)
    except (RecursionError, MemoryError):  # json's C decoder counts its depth against the recursion limit
        raise DataError(f"the {what} is nested too deeply to be read", source, frame) from None
    except ValueError as exc:
        raise DataError(f"the {what} is not valid JSON ({exc})", source, frame) from None


def read_json(path: str | Path, what: str = "JSON file", frame: str | None = None):
    """A JSON file (UTF-8, :func:`parse_json`).

    Raises:
        DataError: missing, unreadable, not UTF-8, not JSON or nested too deeply, naming the file (and ``frame``).
    """
    return parse_json(read_text(path, what, frame), path, what, frame)


def load_pickle_safely(path: str | Path):
    """Load a pickle that may only contain numpy arrays/scalars and builtin containers.

    Raises:
        DataError: missing, truncated or corrupt file, or a pickle that references any other global
            (which is how a malicious pickle runs code).
    """
    path = Path(path)
    if not path.is_file():
        raise DataError("info file does not exist", path)
    try:
        with open(path, "rb") as f:
            return _RestrictedUnpickler(f).load()
    except UnsafePickleError as exc:
        raise DataError(f"unsafe pickle: {exc}", path) from exc
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError,
            ImportError) as exc:
        raise DataError(f"truncated or corrupt pickle: {type(exc).__name__}: {exc}", path) from exc


def read_point_file(
    path: str | Path,
    num_channels: int,
    frame: str | None = None,
    nonfinite: str = "error",
    channels: tuple[str, ...] | None = None,
) -> np.ndarray:
    """Read a raw float32 point file (nuScenes ``.pcd.bin``, KITTI ``velodyne/*.bin``).

    Args:
        path: the file.
        num_channels: float32 values per point (5 for nuScenes, 4 for KITTI).
        frame: frame id for error messages.
        nonfinite: ``"error"`` to reject NaN/inf points, ``"drop"`` to drop them with a logged warning.
        channels: the ``num_channels`` names the loader expects (nuScenes: x, y, z, intensity, ring); they say
            which columns the value checks may judge (see :mod:`hqov3d.data.point_layout`). None: x, y, z,
            intensity, then columns of unknown meaning (not judged).

    Returns:
        (N, num_channels) float32 array.

    Raises:
        DataError: missing file, an image or text file, a size that is not a whole number of records, values that
            do not fit ``num_channels`` features (the message says which count fits), an empty cloud, or NaN/inf
            points or points beyond ``MAX_POINT_RANGE_M`` (with ``nonfinite="error"``).
    """
    path = Path(path)
    channels = check_channels(channels, num_channels)
    if not path.is_file():
        raise DataError("point file does not exist", path, frame)
    size = path.stat().st_size
    if size == 0:
        raise DataError("empty point cloud", path, frame)
    what = sniff_not_points(path)
    if what is not None:
        raise DataError(f"not a raw float32 point file: this is {what}", path, frame)
    record = 4 * num_channels
    if size % record:
        hint = f"; {layout_hint(np.fromfile(path, dtype=np.float32), num_channels)}" if size % 4 == 0 else ""
        raise DataError(f"truncated point file: {size} bytes is not a multiple of the {record}-byte record "
                        f"({num_channels} float32 channels){hint}", path, frame)
    flat = np.fromfile(path, dtype=np.float32)
    points = flat.reshape(-1, num_channels)
    wrong = implausible(points, channels)
    if wrong:
        raise DataError(f"read as {num_channels} float32 features per point, the values are implausible "
                        f"({'; '.join(wrong)}): wrong feature count? {layout_hint(flat, num_channels)}", path, frame)
    return drop_bad_points(points, path, frame, nonfinite)


def drop_bad_points(points: np.ndarray, path: Path, frame: str | None, nonfinite: str = "error",
                    checked: int | None = None) -> np.ndarray:
    """Refuse (``nonfinite="error"``) or drop with a logged count (``"drop"``) the points with a NaN/inf value in
    their first ``checked`` channels (default: all) or a coordinate beyond ``MAX_POINT_RANGE_M``.

    Raises:
        DataError: bad points under ``"error"``; no point left under ``"drop"``.
    """
    nan = ~finite_rows(points[:, :checked])
    far = ~nan & beyond_range(points)
    bad = nan | far
    if not bad.any():
        return points
    n_nan, n_far, n_bad = int(nan.sum()), int(far.sum()), int(bad.sum())
    beyond = f"a coordinate beyond {MAX_POINT_RANGE_M:g} m (no sensor ranges that far)"
    what = "NaN/inf values" if not n_far else beyond if not n_nan else \
        f"NaN/inf values ({n_nan}) or {beyond} ({n_far})"
    if nonfinite != "drop":
        raise DataError(f"{n_bad} of {len(points)} points have {what} (pass nonfinite='drop' to drop them)",
                        path, frame)
    log.warning("%s: frame %s: dropping %d points with %s", path, frame, n_bad, what)
    points = points[~bad]
    if len(points) == 0:
        raise DataError(f"no finite points within {MAX_POINT_RANGE_M:g} m", path, frame)
    return points


def image_size_of(path: str | Path, frame: str | None = None) -> tuple[int, int] | None:
    """(width, height) from an image's header, or None if the file is missing or unreadable.

    Raises:
        DataError: a header declaring a side of 0 or over ``MAX_IMAGE_SIDE`` (read from the header only).
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            size = img.size
    except (OSError, UnidentifiedImageError):
        return None
    if not all(0 < side <= MAX_IMAGE_SIDE for side in size):
        raise DataError(f"image header declares an absurd size {size[0]}x{size[1]} (sides must lie in "
                        f"1-{MAX_IMAGE_SIDE} px)", path, frame)
    return size


def resolve_data_path(recorded: str, roots: list[Path], subdirs: tuple[str, ...] = ()) -> Path:
    """Find a file an info file refers to.

    Info files record paths relative to wherever the converter ran (``./data/nuscenes/samples/...``) or bare
    file names. Try the path as recorded, then below each root: as recorded, from its ``samples/`` or
    ``sweeps/`` component on, and inside each of ``subdirs``. Returns the first existing candidate, else the
    most likely one (for the error message).
    """
    rec = Path(recorded)
    candidates = [rec] if rec.is_absolute() else []
    parts = rec.parts
    tail = None
    for marker in ("samples", "sweeps"):
        if marker in parts:
            tail = Path(*parts[parts.index(marker):])
            break
    for root in roots:
        if tail is not None:
            candidates.append(root / tail)
        candidates.append(root / rec)
        for sub in subdirs:
            candidates.append(root / sub / rec.name)
    if not rec.is_absolute():
        candidates.append(rec)
    for cand in candidates:
        if cand.is_file():
            return cand
    return candidates[0]
