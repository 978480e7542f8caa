"""Solid primitives the synthetic world is built from, and how each object class is composed of them.

Objects are not their annotation cuboids: a car is a body with a hood and a narrower glass cabin on wheels, a
pedestrian two legs, a torso and a head, a cone a tapered solid on a base plate. Every primitive stays inside
the annotated box, as real objects do, and its material decides LiDAR reflectivity and image colour.

Primitive kinds (all upright, in the world frame):
* ``BOX``: centre (x, y, z), size (l, w, h), yaw.
* ``CONE``: truncated vertical cone; centre = base centre, size = (bottom radius, top radius, height).
* ``SPHEROID``: centre, size = (horizontal radius, horizontal radius, vertical radius).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BOX, CONE, SPHEROID = 0, 1, 2

# material -> (LiDAR reflectivity, porosity (share of rays that pass), RGB colour or None = instance colour,
#              specularity: the return falls off as cos(incidence) ** specularity; glossy car paint and glass
#              send grazing rays away, matte cloth and concrete scatter them back)
MATERIALS: dict[str, tuple[float, float, tuple[int, int, int] | None, float]] = {
    "paint": (0.45, 0.0, None, 3.0),
    "glass": (0.08, 0.35, (40, 50, 60), 4.0),
    "tyre": (0.06, 0.0, (25, 25, 25), 1.0),
    "metal": (0.35, 0.0, (120, 120, 125), 2.0),
    "cloth": (0.30, 0.0, None, 0.5),
    "skin": (0.35, 0.0, (200, 160, 130), 0.5),
    "cone": (0.85, 0.0, (250, 110, 20), 0.5),
    "concrete": (0.40, 0.0, (175, 175, 165), 0.5),
    "foliage": (0.18, 0.45, (60, 110, 45), 0.3),
    "bark": (0.20, 0.0, (90, 65, 40), 0.5),
    "building": (0.30, 0.0, None, 0.5),
    "pole": (0.50, 0.0, (150, 150, 150), 0.5),
    "kerb": (0.25, 0.0, (150, 150, 145), 0.5),
    "ground": (0.10, 0.0, (85, 85, 90), 0.5),
}
MATERIAL_IDS = {name: i for i, name in enumerate(MATERIALS)}
REFLECTIVITY = np.array([m[0] for m in MATERIALS.values()])
POROSITY = np.array([m[1] for m in MATERIALS.values()])
SPECULARITY = np.array([m[3] for m in MATERIALS.values()])
#: Materials whose colour varies per instance (paint, cloth, facades): their reflectivity follows the colour's
#: brightness, so a black car returns far fewer LiDAR points at range than a white one, as real ones do.
TINTED = np.array([m[2] is None for m in MATERIALS.values()])


def reflectivity(material: np.ndarray, color: np.ndarray) -> np.ndarray:
    """(K,) LiDAR reflectivity of surfaces with (K,) material ids and (K, 3) uint8 colours."""
    luminance = color.astype(np.float64) @ np.array([0.299, 0.587, 0.114]) / 255.0
    return REFLECTIVITY[material] * np.where(TINTED[material], 0.25 + 1.5 * luminance, 1.0)


@dataclass
class Primitives:
    """Struct of arrays for P primitives.

    Attributes:
        kind: (P,) BOX / CONE / SPHEROID.
        center: (P, 3) see module docstring.
        size: (P, 3) see module docstring.
        yaw: (P,) radians.
        owner: (P,) index of the object a primitive belongs to, -1 for background.
        material: (P,) index into ``MATERIALS``.
        color: (P, 3) uint8 base colour for rendering.
    """

    kind: np.ndarray
    center: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    owner: np.ndarray
    material: np.ndarray
    color: np.ndarray

    @staticmethod
    def empty() -> "Primitives":
        return Primitives(np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, int),
                          np.zeros(0, int), np.zeros((0, 3), np.uint8))

    @staticmethod
    def concat(parts: list["Primitives"]) -> "Primitives":
        parts = [p for p in parts if len(p)] or [Primitives.empty()]
        return Primitives(*[np.concatenate([getattr(p, f) for p in parts]) for f in
                            ("kind", "center", "size", "yaw", "owner", "material", "color")])

    def __len__(self) -> int:
        return len(self.kind)

    def bounding_radius(self) -> np.ndarray:
        """(P,) radius of each primitive's footprint around its centre's xy."""
        r = np.where(self.kind == BOX, np.hypot(self.size[:, 0], self.size[:, 1]) / 2.0,
                     np.maximum(self.size[:, 0], self.size[:, 1]))
        return r

    def z_range(self) -> tuple[np.ndarray, np.ndarray]:
        """(P,), (P,) bottom and top heights."""
        z = self.center[:, 2]
        lo = np.where(self.kind == BOX, z - self.size[:, 2] / 2, np.where(self.kind == CONE, z, z - self.size[:, 2]))
        hi = np.where(self.kind == BOX, z + self.size[:, 2] / 2, z + self.size[:, 2])
        return lo, hi


class _Builder:
    """Collects primitives in an object's local frame (origin at the box centre, x along the heading)."""

    def __init__(self, length: float, width: float, height: float):
        self.l, self.w, self.h = length, width, height
        self.rows: list[tuple[int, tuple, tuple, float, str, tuple | None]] = []

    def box(self, x, y, z_bottom, length, width, height, material, yaw=0.0, color=None):
        """A box given by its bottom-centre offset (z from the object's bottom) and size."""
        self.rows.append((BOX, (x, y, z_bottom + height / 2 - self.h / 2), (length, width, height), yaw,
                          material, color))

    def cone(self, x, y, z_bottom, r_bottom, r_top, height, material, color=None):
        self.rows.append((CONE, (x, y, z_bottom - self.h / 2), (r_bottom, r_top, height), 0.0, material, color))

    def spheroid(self, x, y, z_center, r_xy, r_z, material, color=None):
        self.rows.append((SPHEROID, (x, y, z_center - self.h / 2), (r_xy, r_xy, r_z), 0.0, material, color))


def _wheels(b: _Builder, xs, diameter, material="tyre"):
    for x in xs:
        for side in (1, -1):
            b.box(x, side * (b.w / 2 - 0.11), 0.0, diameter, 0.2, diameter, material)


def _rider(b: _Builder, x, seat_z, rng):
    torso = min(0.6, b.h - seat_z - 0.24)
    if torso < 0.25:
        return
    b.cone(x, 0.0, seat_z, 0.17, 0.15, torso, "cloth")
    b.spheroid(x, 0.0, seat_z + torso + 0.11, 0.1, 0.12, "skin")


def object_shape(name: str, size: np.ndarray, rng: np.random.Generator, with_rider: bool = False) -> _Builder:
    """Primitives of one object of class ``name`` with annotation size (l, w, h), in its local frame."""
    length, width, height = (float(v) for v in size)
    b = _Builder(length, width, height)
    jitter = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    if name == "car":
        clearance, body = 0.12 * height, jitter(0.40, 0.48) * height
        b.box(0.0, 0.0, clearance, length, width, body, "paint")
        cabin_l = jitter(0.45, 0.6) * length
        b.box(-jitter(0.03, 0.12) * length, 0.0, clearance + body, cabin_l, 0.86 * width,
              height - clearance - body, "glass")
        _wheels(b, (0.33 * length, -0.33 * length), min(0.7, 2.4 * clearance))
    elif name in ("truck", "construction_vehicle"):
        cab_l = jitter(0.2, 0.3) * length
        b.box(length / 2 - cab_l / 2, 0.0, 0.15 * height, cab_l, width, jitter(0.6, 0.8) * height, "paint")
        if name == "truck":
            b.box(-cab_l / 2 - 0.05, 0.0, 0.18 * height, length - cab_l - 0.1, width, 0.82 * height, "metal")
        else:
            b.box(-cab_l / 2, 0.0, 0.1 * height, length - cab_l, width, 0.45 * height, "paint")
            b.box(-cab_l / 2, 0.0, 0.55 * height, 0.5 * (length - cab_l), 0.5 * width, 0.45 * height, "glass")
            b.box(length / 2 - cab_l - 0.3 * length, 0.0, 0.75 * height, 0.3 * length, 0.15 * width,
                  0.12 * height, "metal", yaw=0.0)
        _wheels(b, (0.38 * length, -0.1 * length, -0.35 * length), 0.3 * height)
    elif name == "bus":
        b.box(0.0, 0.0, 0.1 * height, length, width, 0.55 * height, "paint")
        b.box(0.0, 0.0, 0.65 * height, length, 0.98 * width, 0.35 * height, "glass")
        _wheels(b, (0.32 * length, -0.3 * length), 0.28 * height)
    elif name == "trailer":
        b.box(-0.05 * length, 0.0, 0.28 * height, 0.9 * length, width, 0.72 * height, "metal")
        b.box(0.45 * length, 0.0, 0.28 * height, 0.1 * length, 0.1 * width, 0.1 * height, "metal")
        _wheels(b, (-0.3 * length, -0.38 * length), 0.26 * height)
    elif name == "pedestrian":
        leg_h = jitter(0.44, 0.5) * height
        scale = min(length, width) / 0.68
        for side in (1, -1):
            b.cone(jitter(-0.1, 0.1) * length, side * 0.09 * scale, 0.0, 0.075 * scale, 0.09 * scale, leg_h, "cloth")
        torso_h = 0.36 * height
        b.cone(0.0, 0.0, leg_h, 0.16 * scale, 0.2 * scale, torso_h, "cloth")
        head_r = min(0.11, (height - leg_h - torso_h) / 2)
        b.spheroid(0.0, 0.0, height - head_r, 0.9 * head_r, head_r, "skin")
    elif name in ("bicycle", "motorcycle"):
        wheel = min(0.7 if name == "bicycle" else 0.62, 0.55 * height)
        for x in (length / 2 - wheel / 2, -length / 2 + wheel / 2):
            b.box(x, 0.0, 0.0, wheel, 0.08 if name == "bicycle" else 0.14, wheel, "tyre")
        if name == "motorcycle":
            b.box(0.0, 0.0, 0.25 * wheel, length - wheel, 0.6 * width, 0.55 * wheel, "paint")
        else:
            b.box(0.0, 0.0, 0.55 * wheel, length - wheel, 0.05, 0.1, "metal")
        if with_rider:
            _rider(b, -0.1 * length, wheel * 0.95, rng)
    elif name == "traffic_cone":
        r = min(length, width) / 2
        b.box(0.0, 0.0, 0.0, 2 * r, 2 * r, 0.04, "cone", color=(30, 30, 30))
        b.cone(0.0, 0.0, 0.04, 0.8 * r, 0.12 * r, height - 0.04, "cone")
    elif name == "barrier":
        b.box(0.0, 0.0, 0.0, length, width, 0.45 * height, "concrete")
        b.box(0.0, 0.0, 0.45 * height, 0.55 * length, width, 0.55 * height, "concrete")
    else:
        b.box(0.0, 0.0, 0.0, length, width, height, "metal")
    return b


def place(builder: _Builder, box: np.ndarray, owner: int, base_color: np.ndarray) -> Primitives:
    """Put an object's local primitives into the world at ``box`` (7,)."""
    n = len(builder.rows)
    kind = np.array([r[0] for r in builder.rows], dtype=int)
    local = np.array([r[1] for r in builder.rows], dtype=np.float64)
    size = np.array([r[2] for r in builder.rows], dtype=np.float64)
    c, s = np.cos(box[6]), np.sin(box[6])
    center = np.stack([box[0] + c * local[:, 0] - s * local[:, 1], box[1] + s * local[:, 0] + c * local[:, 1],
                       box[2] + local[:, 2]], axis=1)
    material = np.array([MATERIAL_IDS[r[4]] for r in builder.rows], dtype=int)
    color = np.array([r[5] if r[5] is not None else (MATERIALS[r[4]][2] or base_color) for r in builder.rows],
                     dtype=np.uint8).reshape(n, 3)
    yaw = box[6] + np.array([r[3] for r in builder.rows], dtype=np.float64)
    return Primitives(kind, center, size, yaw, np.full(n, owner), material, color)
