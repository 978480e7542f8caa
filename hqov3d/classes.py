"""Class vocabulary: nuScenes detection classes, the paper's size priors, super categories and class split.

Defaults come from the HQ-OV3D paper: Appendix table "Dimension priors" (GPT-4 priors, length/width/height in
metres), Experiments "Open-vocabulary Settings" (base/novel split) and "Training Setup" (super categories).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hqov3d.errors import UnknownClassError

#: The ten nuScenes detection classes, in the devkit's order.
NUSCENES_CLASSES: tuple[str, ...] = (
    "car", "truck", "bus", "trailer", "construction_vehicle",
    "pedestrian", "motorcycle", "bicycle", "traffic_cone", "barrier",
)

#: Paper Appendix: dimension priors (l, w, h) in metres.
SIZE_PRIORS: dict[str, tuple[float, float, float]] = {
    "car": (4.63, 1.97, 1.74),
    "truck": (6.93, 2.51, 2.84),
    "construction_vehicle": (6.37, 2.85, 3.19),
    "bus": (10.50, 2.94, 3.47),
    "trailer": (12.29, 2.90, 3.87),
    "barrier": (0.50, 2.53, 0.98),
    "motorcycle": (2.11, 0.77, 1.47),
    "bicycle": (1.70, 0.60, 1.28),
    "pedestrian": (0.73, 0.67, 1.77),
    "traffic_cone": (0.41, 0.41, 1.07),
}

#: Paper, Training Setup: super categories grouping classes of similar geometry.
SUPER_CATEGORIES: dict[str, int] = {
    "car": 0, "truck": 0, "construction_vehicle": 0,
    "bus": 1, "trailer": 1,
    "barrier": 2,
    "motorcycle": 3, "bicycle": 3,
    "pedestrian": 4, "traffic_cone": 4,
}

#: Paper, Open-vocabulary Settings.
BASE_CLASSES: tuple[str, ...] = ("car", "construction_vehicle", "trailer", "barrier", "bicycle", "pedestrian")
NOVEL_CLASSES: tuple[str, ...] = ("truck", "bus", "motorcycle", "traffic_cone")

#: KITTI object / tracking label types (``DontCare`` regions are not objects).
KITTI_CLASSES: tuple[str, ...] = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc")

#: Argoverse 1 (3D tracking) ``label_class`` values.
ARGOVERSE_CLASSES: tuple[str, ...] = (
    "VEHICLE", "LARGE_VEHICLE", "BUS", "SCHOOL_BUS", "ARTICULATED_BUS", "TRAILER", "EMERGENCY_VEHICLE",
    "PEDESTRIAN", "STROLLER", "WHEELCHAIR", "BICYCLE", "BICYCLIST", "MOTORCYCLE", "MOTORCYCLIST", "MOPED",
    "ON_ROAD_OBSTACLE", "OTHER_MOVER", "ANIMAL",
)

#: Size priors (l, w, h) in metres of the native classes of KITTI and Argoverse, with their source:
#: ``measured``: median over >= 10 distinct objects (tracks) of the real boxes in ../shared/data
#: (``python bench/priors.py`` measures them; ``tests/test_priors.py`` checks these values against it);
#: ``FPN``: KITTI train-set means published with Frustum PointNets (Qi et al., CVPR 2018, ``g_type_mean_size``);
#: ``estimate``: a typical size where neither exists. Native classes not listed take the paper's prior of their
#: nuScenes class (:data:`CLASS_ALIASES`; e.g. Argoverse LARGE_VEHICLE -> truck: 4 objects here are too few).
NATIVE_PRIORS: dict[str, tuple[tuple[float, float, float], str]] = {
    "Car": ((3.90, 1.62, 1.50), "measured"),  # 44 objects; FPN: 3.88, 1.63, 1.53
    "Pedestrian": ((0.89, 0.65, 1.70), "measured"),  # 12 objects; FPN: 0.84, 0.66, 1.76
    "Van": ((5.07, 1.90, 2.21), "FPN"),
    "Truck": ((10.14, 2.59, 3.25), "FPN"),
    "Person_sitting": ((0.80, 0.60, 1.27), "FPN"),
    "Cyclist": ((1.76, 0.60, 1.74), "FPN"),
    "Tram": ((16.17, 2.53, 3.53), "FPN"),
    "Misc": ((3.64, 1.54, 1.92), "FPN"),
    "VEHICLE": ((4.04, 1.86, 1.78), "measured"),  # 78 objects
    "PEDESTRIAN": ((0.60, 0.72, 1.91), "measured"),  # 10 objects
    "ON_ROAD_OBSTACLE": ((0.22, 0.45, 0.87), "measured"),  # 16 objects (cones, barrels, posts)
    "OTHER_MOVER": ((1.01, 1.37, 1.64), "estimate"),  # the 2 objects here
    "ARTICULATED_BUS": ((18.0, 2.55, 3.0), "estimate"),
    "ANIMAL": ((1.0, 0.4, 0.7), "estimate"),
    "STROLLER": ((0.9, 0.6, 1.05), "estimate"),
    "WHEELCHAIR": ((1.1, 0.7, 1.3), "estimate"),
}

#: Every built-in prior: the paper's ten and the native classes'.
PRIORS: dict[str, tuple[float, float, float]] = {**SIZE_PRIORS, **{k: v for k, (v, _) in NATIVE_PRIORS.items()}}

#: How other vocabularies map onto nuScenes detection names (KITTI's, and common open-vocabulary prompts).
#: Names not listed map to themselves if they are nuScenes names, else to nothing.
CLASS_ALIASES: dict[str, str] = {
    "Car": "car", "Van": "car", "Truck": "truck", "Pedestrian": "pedestrian", "Person_sitting": "pedestrian",
    "Cyclist": "bicycle", "Tram": "bus",
    "VEHICLE": "car", "EMERGENCY_VEHICLE": "car", "LARGE_VEHICLE": "truck", "BUS": "bus", "SCHOOL_BUS": "bus",
    "ARTICULATED_BUS": "bus", "TRAILER": "trailer", "PEDESTRIAN": "pedestrian", "BICYCLE": "bicycle",
    "BICYCLIST": "bicycle", "MOTORCYCLE": "motorcycle", "MOTORCYCLIST": "motorcycle", "MOPED": "motorcycle",
    "ON_ROAD_OBSTACLE": "traffic_cone",
    "construction vehicle": "construction_vehicle", "traffic cone": "traffic_cone", "person": "pedestrian",
    "motorbike": "motorcycle", "bike": "bicycle",
}


def to_nuscenes_name(name: str) -> str | None:
    """The nuScenes detection name for a class name of any vocabulary, or None if it has none."""
    if name in NUSCENES_CLASSES:
        return name
    alias = CLASS_ALIASES.get(name)
    if alias is None:
        alias = CLASS_ALIASES.get(name.lower()) or CLASS_ALIASES.get(name.replace("_", " ").lower())
    if alias is None and name.lower().replace(" ", "_") in NUSCENES_CLASSES:
        alias = name.lower().replace(" ", "_")
    return alias


def name_words(name: str) -> str:
    """A name reduced to lower-case words: ``Person_sitting``, ``person sitting`` and ``PERSON-SITTING`` agree."""
    return " ".join(name.strip().lower().replace("_", " ").replace("-", " ").split())


#: Native class names of the vocabularies this project knows that are not nuScenes names by their words: they never
#: stand for a nuScenes class in another dataset (``Van`` is KITTI's, ``VEHICLE`` Argoverse's; ``Truck`` is a truck).
FOREIGN_NATIVE = frozenset(n for n in KITTI_CLASSES + ARGOVERSE_CLASSES
                           if name_words(n) not in {name_words(c) for c in NUSCENES_CLASSES})


@dataclass(frozen=True)
class ClassMap:
    """The classes a user asked for, resolved against one dataset's native class names.

    Attributes:
        classes: the classes as the user typed them, in order; outputs and tables name classes this way.
        members: user class -> the native names of the dataset it covers (one or more, never shared).
        vocabulary: the dataset's native names.
    """

    classes: tuple[str, ...]
    members: dict[str, tuple[str, ...]]
    vocabulary: tuple[str, ...] = ()

    def class_of(self, native: str) -> str | None:
        """The user class a native annotation name belongs to, or None."""
        return self._native.get(native)

    @property
    def _native(self) -> dict[str, str]:
        return {n: c for c, ns in self.members.items() for n in ns}

    def label_to_class(self) -> dict[str, str]:
        """Native name -> user class (what a GT2D seeker matches annotations with), plus each class itself."""
        return {**{c: c for c in self.classes}, **self._native}

    def user_names(self, natives) -> list[str | None]:
        """User class per native name (None where the name is not asked for)."""
        table = self._native
        return [table.get(n) for n in natives]

    def nuscenes_name(self, cls: str) -> str | None:
        """The nuScenes detection name of a user class (via its first member), or None."""
        for name in (cls, *self.members.get(cls, ())):
            nus = to_nuscenes_name(name)
            if nus is not None:
                return nus
        return None


def resolve_classes(requested, vocabulary, dataset: str = "this dataset",
                    native_elsewhere: frozenset[str] = frozenset(), open_vocabulary: bool = False) -> ClassMap:
    """Resolve user-typed class names against a dataset's native names.

    A requested name matches, in this order: a native name exactly; a native name case- and separator-insensitively
    (``car`` -> KITTI ``Car``, ``person sitting`` -> ``Person_sitting``); else, unless it is another dataset's own
    class name (Argoverse ``VEHICLE`` on KITTI), every native name whose nuScenes detection name it is or aliases
    (``traffic_cone`` -> Argoverse ``ON_ROAD_OBSTACLE``). A native class is never pulled in any other way: on KITTI
    ``Car`` does not bring ``Van``. ``native_elsewhere``: more names to treat as other datasets' own (several
    datasets train one model: KITTI's ``Car`` must not bring Argoverse's EMERGENCY_VEHICLE through ``car``).
    ``open_vocabulary``: a name that matches nothing is a class of its own that no annotation covers (free text for a
    2D detector or a detections file: ``trash can``), instead of an error.

    Raises:
        ValueError: an empty list, an unknown name (the one-line message lists the dataset's names) or two requested
            names covering the same native class.
    """
    requested = [str(c).strip() for c in requested if str(c).strip()]
    if not requested:
        raise UnknownClassError("no classes given")
    vocab = tuple(dict.fromkeys(vocabulary)) or NUSCENES_CLASSES
    by_words: dict[str, list[str]] = {}
    for name in vocab:
        by_words.setdefault(name_words(name), []).append(name)
    members: dict[str, tuple[str, ...]] = {}
    owner: dict[str, str] = {}
    for cls in dict.fromkeys(requested):
        if cls in vocab:
            found = [cls]
        elif name_words(cls) in by_words:
            found = by_words[name_words(cls)]
        elif cls in FOREIGN_NATIVE or cls in native_elsewhere:  # another dataset's own class means only that class
            found = []
        else:
            nus = to_nuscenes_name(cls)
            found = [n for n in vocab if nus is not None and to_nuscenes_name(n) == nus]
        if not found and open_vocabulary:
            members[cls] = ()
            continue
        if not found:
            raise UnknownClassError(f"unknown class {cls!r} for {dataset}: its classes are {', '.join(vocab)} "
                                    f"(or a nuScenes name that maps onto one of them); a class no annotation has "
                                    f"needs a 2D detector or a detections file (--seeker file, grounding-dino, owlv2)")
        for name in found:
            if name in owner:
                raise UnknownClassError(f"classes {owner[name]!r} and {cls!r} both cover {dataset}'s {name!r}: "
                                 "ask for each native class once")
            owner[name] = cls
        members[cls] = tuple(found)
    return ClassMap(tuple(members), members, vocab)


def checked_priors(priors: dict) -> dict[str, tuple[float, float, float]]:
    """Size-prior overrides (class -> [l, w, h] metres) as float triples.

    Raises:
        ValueError: a prior that is not three sizes in (0, 50) m.
    """
    out, bad = {}, {}
    for k, v in priors.items():
        try:
            out[k] = tuple(float(x) for x in v)
        except (TypeError, ValueError):
            bad[k] = v
            continue
        if len(out[k]) != 3 or not all(0 < x < 50 for x in out[k]):
            bad[k] = v
    if bad:
        raise ValueError(f"priors must be [l, w, h] in metres, each in (0, 50): {bad}")
    return out


def find_prior(cls: str, overrides: dict | None = None, members: tuple[str, ...] = ()
               ) -> tuple[np.ndarray | None, str | None]:
    """(3,) size prior (l, w, h) of a user class and where it came from (``user``: an override, ``table``: built
    in), or (None, None) where there is none (:func:`size_prior` has the lookup order)."""
    overrides = overrides or {}
    for table, keys, source in ((overrides, (cls, *members), "user"),
                                (PRIORS, (*members, cls, to_nuscenes_name(cls)), "table")):
        for key in keys:
            if key is not None and key in table:
                return np.asarray(table[key], dtype=np.float64), source
    return None, None


def size_prior(cls: str, overrides: dict | None = None, members: tuple[str, ...] = ()) -> np.ndarray:
    """(3,) size prior (l, w, h) of a user class.

    Looked up in this order: a user override for the class, then for one of its native ``members``; the built-in
    prior (:data:`PRIORS`) of a member (the dataset's own statistics), of the class, of its nuScenes name.

    Raises:
        UnknownClassError: no prior anywhere; the message says how to add one.
    """
    prior, _ = find_prior(cls, overrides, members)
    if prior is not None:
        return prior
    raise UnknownClassError(f"no size prior for class {cls!r}: add one with --set 'priors.{cls}=[l, w, h]', or let "
                            f"the run measure it (sizes.mode = data) (built in: {', '.join(sorted(PRIORS))})")


def resolve_present(requested, vocabulary, dataset: str = "this dataset",
                    native_elsewhere: frozenset[str] = frozenset()) -> tuple[ClassMap | None, list[str]]:
    """Like :func:`resolve_classes`, but names the dataset lacks are returned apart instead of raising (the paper's
    default split on a dataset without some of its classes; several datasets' base classes), and a name covering
    native classes an earlier name already covers (``PEDESTRIAN`` after ``Pedestrian`` on KITTI) adds nothing.
    Returns (the map of the others or None, the lacking)."""
    vocab = tuple(dict.fromkeys(vocabulary)) or NUSCENES_CLASSES
    known, lacking, covered = [], [], set()
    for cls in requested:
        try:
            members = set(resolve_classes([cls], vocab, dataset, native_elsewhere).members[cls])
        except UnknownClassError:
            lacking.append(cls)
            continue
        if not members & covered:
            known.append(cls)
            covered |= members
    return (resolve_classes(known, vocab, dataset, native_elsewhere) if known else None), lacking
