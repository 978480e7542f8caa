"""The built-in native priors marked ``measured`` are what the shared real boxes give, from enough objects."""
from __future__ import annotations

import numpy as np
import pytest

from hqov3d.classes import ARGOVERSE_CLASSES, KITTI_CLASSES, NATIVE_PRIORS, size_prior, to_nuscenes_name
from hqov3d.data import open_dataset
from hqov3d.data.statistics import size_statistics
from tests.support.shared import DATA, need

SOURCES = {"kitti": ("kitti", "kitti_lidar_only", "kitti_tracking"), "argoverse": ("argoverse1/sample_log",)}


@pytest.mark.parametrize("vocab", sorted(SOURCES))
def test_measured_priors_match_the_shared_boxes(vocab):
    folders = [need(DATA / f) for f in SOURCES[vocab]]
    stats = size_statistics([open_dataset(f) for f in folders])
    names = KITTI_CLASSES if vocab == "kitti" else ARGOVERSE_CLASSES
    measured = [n for n in names if NATIVE_PRIORS.get(n, (None, ""))[1] == "measured"]
    assert measured
    for name in measured:
        assert stats[name]["objects"] >= 10, name
        np.testing.assert_allclose(NATIVE_PRIORS[name][0], stats[name]["median_lwh"], atol=0.011, err_msg=name)


def test_every_native_class_has_a_prior():
    for name in KITTI_CLASSES + ARGOVERSE_CLASSES:
        prior = size_prior(name)
        assert prior.shape == (3,) and np.all(prior > 0), name
        assert name in NATIVE_PRIORS or to_nuscenes_name(name) is not None, name
