"""One class vocabulary: what the user typed, resolved against each dataset's native names, both ways."""
from __future__ import annotations

import pytest

from hqov3d.classes import (
    ARGOVERSE_CLASSES,
    KITTI_CLASSES,
    NUSCENES_CLASSES,
    resolve_classes,
    resolve_present,
)
from hqov3d.errors import UnknownClassError
from hqov3d.evaluation.groundtruth import devkit_slots


def test_native_names_exactly_and_case_insensitively():
    cmap = resolve_classes(["Car", "person sitting", "CYCLIST"], KITTI_CLASSES)
    assert cmap.classes == ("Car", "person sitting", "CYCLIST")
    assert cmap.members == {"Car": ("Car",), "person sitting": ("Person_sitting",), "CYCLIST": ("Cyclist",)}
    assert cmap.class_of("Person_sitting") == "person sitting" and cmap.class_of("Van") is None
    assert cmap.user_names(["Van", "Car", "DontCare"]) == [None, "Car", None]


def test_a_native_class_is_never_pulled_in_through_an_unrequested_mapping():
    assert resolve_classes(["car"], KITTI_CLASSES).members == {"car": ("Car",)}  # Van maps to car too, not asked
    both = resolve_classes(["car", "Van"], KITTI_CLASSES)
    assert both.members == {"car": ("Car",), "Van": ("Van",)}


def test_nuscenes_names_reach_other_vocabularies_and_back():
    cmap = resolve_classes(["traffic_cone", "truck", "pedestrian"], ARGOVERSE_CLASSES)
    assert cmap.members == {"traffic_cone": ("ON_ROAD_OBSTACLE",), "truck": ("LARGE_VEHICLE",),
                            "pedestrian": ("PEDESTRIAN",)}
    assert cmap.label_to_class()["ON_ROAD_OBSTACLE"] == "traffic_cone"
    assert resolve_classes(["LARGE_VEHICLE"], ARGOVERSE_CLASSES).nuscenes_name("LARGE_VEHICLE") == "truck"
    assert resolve_classes(["traffic cone"], NUSCENES_CLASSES).members == {"traffic cone": ("traffic_cone",)}


def test_unknown_empty_and_overlapping_requests_are_errors():
    with pytest.raises(UnknownClassError, match=r"unknown class 'motorcycle' for KITTI: its classes are Car, Van"):
        resolve_classes(["motorcycle"], KITTI_CLASSES, "KITTI")
    with pytest.raises(UnknownClassError, match="no classes"):
        resolve_classes([" ", ""], KITTI_CLASSES)
    with pytest.raises(UnknownClassError, match="both cover"):
        resolve_classes(["Car", "car"], KITTI_CLASSES)
    present, lacking = resolve_present(["car", "barrier", "pedestrian"], KITTI_CLASSES)
    assert present.classes == ("car", "pedestrian") and lacking == ["barrier"]


def test_devkit_slots_are_distinct_and_prefer_the_nuscenes_name():
    slots = devkit_slots(resolve_classes(["Car", "Van", "Truck", "Tram"], KITTI_CLASSES))
    assert slots["Car"] == "car" and slots["Truck"] == "truck" and slots["Tram"] == "bus"
    assert len(set(slots.values())) == 4 and slots["Van"] in NUSCENES_CLASSES


def test_another_datasets_own_class_does_not_map_through_nuscenes():
    with pytest.raises(UnknownClassError, match="unknown class 'VEHICLE'"):
        resolve_classes(["VEHICLE"], KITTI_CLASSES)  # Argoverse's VEHICLE is not KITTI's Car (nor Van)
    with pytest.raises(UnknownClassError, match="unknown class 'Van'"):
        resolve_classes(["Van"], ARGOVERSE_CLASSES)
    assert resolve_classes(["Truck"], ARGOVERSE_CLASSES).members == {"Truck": ("LARGE_VEHICLE",)}  # a truck


def test_free_text_is_a_class_of_its_own_only_with_an_open_vocabulary():
    cmap = resolve_classes(["trash can", "car"], KITTI_CLASSES, open_vocabulary=True)
    assert cmap.classes == ("trash can", "car") and cmap.members == {"trash can": (), "car": ("Car",)}
    assert cmap.class_of("Car") == "car"  # no annotation is the trash can's
    with pytest.raises(UnknownClassError, match="needs a 2D detector or a detections file"):
        resolve_classes(["trash can"], KITTI_CLASSES)


def test_a_native_name_wins_over_a_nuscenes_mapping():
    """A converted KITTI-format set with a ``bicycle`` class: ``bicycle`` is that class, not KITTI's Cyclist."""
    from hqov3d.data.kitti import label_vocabulary

    vocab = label_vocabulary(["Car", "Cyclist", "bicycle", "rider", "DontCare", "moped_scooter"])
    assert vocab == ("Car", "Cyclist", "bicycle", "moped_scooter", "rider")  # KITTI's order, then the set's own
    assert resolve_classes(["bicycle"], vocab).members == {"bicycle": ("bicycle",)}
    assert resolve_classes(["cyclist"], vocab).members == {"cyclist": ("Cyclist",)}
    assert label_vocabulary([]) == KITTI_CLASSES and label_vocabulary(["DontCare"]) == KITTI_CLASSES


def test_a_class_without_any_prior_says_how_to_get_a_size():
    from hqov3d.classes import find_prior, size_prior

    assert find_prior("trash can") == (None, None)
    prior, source = find_prior("Car", {}, ("Car",))
    assert source == "table" and prior.shape == (3,)
    assert find_prior("trash can", {"trash can": (0.6, 0.6, 1.0)})[1] == "user"
    with pytest.raises(UnknownClassError, match="sizes.mode = data"):
        size_prior("trash can")
