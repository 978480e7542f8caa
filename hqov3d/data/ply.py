"""A strict reader of the vertex data of binary little-endian PLY files (Argoverse 1 ``lidar/PC_<ns>.ply``).

Our own reader rather than ``plyfile``: it checks the body size against the header before allocating anything.

Accepted: a ``ply`` magic line, ``format binary_little_endian 1.0``, ``comment``/``obj_info`` lines, ``element
vertex N`` as the first element with scalar ``property <type> <name>`` lines, and ``end_header``. Elements after
the vertex element are allowed (their data follows the vertices and is not read). Refused, each with a
``DataError`` naming the file and frame: ascii or big-endian bodies, list properties, an element before
``vertex``, a missing ``end_header``, and a body shorter (or, in a vertex-only file, longer) than N records.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hqov3d.data.io import is_ascii_number
from hqov3d.errors import DataError

#: PLY scalar type names (both spellings) -> little-endian numpy type codes.
PLY_TYPES: dict[str, str] = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "<i2", "int16": "<i2", "ushort": "<u2", "uint16": "<u2",
    "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4",
    "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8",
}
#: A header longer than this without ``end_header`` is not a PLY header (real ones are a few hundred bytes).
MAX_HEADER_BYTES = 64 * 1024
_END = b"end_header"


def _parse_header(head: bytes, path: Path, frame: str | None) -> tuple[int, int, np.dtype, bool]:
    """Parse the ASCII header at the start of ``head``.

    Returns:
        (header length in bytes, vertex count N, structured vertex dtype, whether other elements follow).
    """
    def fail(reason: str) -> DataError:
        return DataError(f"PLY header: {reason}", path, frame)

    if not head.startswith(b"ply"):
        raise fail("not a PLY file (no 'ply' magic line)")
    # end_header must be a whole line; the body starts right after its newline.
    pos = head.find(b"\n" + _END)
    stop = -1 if pos < 0 else head.find(b"\n", pos + 1 + len(_END))
    if stop < 0 or head[pos + 1 + len(_END):stop].strip(b"\r \t"):
        raise fail(f"no 'end_header' line in the first {len(head)} bytes (missing, or not a PLY header)")
    try:
        lines = head[:pos].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise fail("header is not ASCII") from None
    fmt, count, fields, later = None, None, [], False
    element = None
    for line_no, line in enumerate(lines[1:], 2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = " ".join(words[1:])
            if words[1:2] != ["binary_little_endian"]:
                raise fail(f"format {fmt!r} is not supported (only binary_little_endian)")
        elif words[0] == "element":
            if len(words) != 3:
                raise fail(f"line {line_no}: expected 'element <name> <count>', got {line!r}")
            element = words[1]
            if count is None and element != "vertex":
                raise fail(f"line {line_no}: element {element!r} before 'vertex' is not supported")
            if element == "vertex":
                if count is not None:
                    raise fail(f"line {line_no}: a second vertex element")
                if not is_ascii_number(words[2]):
                    raise fail(f"line {line_no}: vertex count {words[2]!r} is not a non-negative integer")
                count = int(words[2])
            else:
                later = True
        elif words[0] == "property":
            if element is None:
                raise fail(f"line {line_no}: property before any element")
            if element != "vertex":
                continue  # properties of later elements: not read
            if words[1:2] == ["list"]:
                raise fail(f"line {line_no}: list property {words[-1]!r} in vertex is not supported")
            if len(words) != 3 or words[1] not in PLY_TYPES:
                raise fail(f"line {line_no}: expected 'property <scalar type> <name>', got {line!r}")
            if words[2] in (name for name, _ in fields):
                raise fail(f"line {line_no}: duplicate vertex property {words[2]!r}")
            fields.append((words[2], PLY_TYPES[words[1]]))
        else:
            raise fail(f"line {line_no}: unknown header keyword {words[0]!r}")
    if fmt is None:
        raise fail("no 'format' line")
    if count is None:
        raise fail("no 'element vertex' line")
    if not fields:
        raise fail("the vertex element has no properties")
    return stop + 1, count, np.dtype(fields), later


def read_ply_vertices(path: str | Path, frame: str | None = None) -> np.ndarray:
    """Read the vertex element of a binary little-endian PLY file.

    Args:
        path: the file.
        frame: frame id for error messages.

    Returns:
        (N,) structured array with one field per vertex property (``arr["x"]`` etc.), in header order.

    Raises:
        DataError: missing file, a header this reader refuses (see the module docstring), or a body whose size
            does not match N records; sizes are checked before any body data is read.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError("point file does not exist", path, frame)
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(MAX_HEADER_BYTES)
    header_len, count, dtype, later = _parse_header(head, path, frame)
    body, need = size - header_len, count * dtype.itemsize  # Python ints: no overflow for absurd counts
    if body < need:
        raise DataError(f"truncated PLY body: the header declares {count} vertices of {dtype.itemsize} bytes "
                        f"({need} bytes) but {body} bytes follow the header", path, frame)
    if body > need and not later:
        raise DataError(f"{body - need} unexpected bytes after the {count} vertices (no other element declared)",
                        path, frame)
    return np.fromfile(path, dtype=dtype, count=count, offset=header_len)


def read_ply(path: str | Path, frame: str | None = None) -> dict[str, np.ndarray]:
    """Vertex properties of a PLY file as a dict name -> (N,) array (see ``read_ply_vertices``)."""
    data = read_ply_vertices(path, frame)
    return {name: data[name] for name in data.dtype.names}
