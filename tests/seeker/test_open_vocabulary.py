"""GroundingDINO, OWLv2 and SAM adapters, run through transformers on tiny random-weight checkpoints."""
from __future__ import annotations

import numpy as np
import pytest

from hqov3d.data import open_dataset
from hqov3d.errors import DataError
from hqov3d.seeker import SeekerConfig, detections_for_frame, make_mask_source, make_seeker

CLASSES = {c: c for c in ("truck", "bus", "motorcycle", "traffic_cone")}


@pytest.fixture(scope="module")
def demo_frame(nuscenes_demo_info):
    ds = open_dataset(nuscenes_demo_info)
    return ds.load_frame(ds.frame_ids()[0])


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["grounding-dino", "owlv2"])
def test_detector_runs_on_the_six_real_images(kind, tiny_models, demo_frame):
    cfg = SeekerConfig(seeker=kind, model_dir=str(tiny_models[kind]), score_threshold=0.0, text_threshold=0.0,
                       min_box_pixels=1.0)
    dets = make_seeker(cfg).detect(demo_frame, CLASSES)
    assert dets, "random weights with a zero threshold still return boxes"
    assert {d.camera for d in dets} <= set(demo_frame.cameras)
    for d in dets:
        w, h = demo_frame.cameras[d.camera].image_size
        assert 0 <= d.box[0] < d.box[2] <= w and 0 <= d.box[1] < d.box[3] <= h
        assert d.class_name in CLASSES and 0.0 <= d.score <= 1.0
    high = make_seeker(SeekerConfig(seeker=kind, model_dir=str(tiny_models[kind]), score_threshold=0.999999,
                                    text_threshold=0.0)).detect(demo_frame, CLASSES)
    assert len(high) < len(dets)


def test_wrong_or_missing_weights(tiny_models, tmp_path):
    with pytest.raises(DataError, match="the weights are a 'owlv2' model, not grounding-dino"):
        make_seeker(SeekerConfig(seeker="grounding-dino", model_dir=str(tiny_models["owlv2"])))
    with pytest.raises(DataError, match="weights folder does not exist"):
        make_seeker(SeekerConfig(seeker="owlv2", model_dir=str(tmp_path / "none")))
    with pytest.raises(ValueError, match="needs local weights"):
        make_seeker(SeekerConfig(seeker="owlv2"))


def test_sam_masks_fill_each_box(tiny_models, demo_frame):
    cfg = SeekerConfig(seeker="gt2d", masks="sam", sam_dir=str(tiny_models["sam"]))
    dets = detections_for_frame(make_seeker(cfg), make_mask_source(cfg), demo_frame, CLASSES)
    assert dets
    for d in dets:
        x0, y0 = d.origin
        assert d.mask is not None and d.mask.dtype == bool
        assert d.mask.shape == (int(np.ceil(d.box[3])) - y0, int(np.ceil(d.box[2])) - x0)
