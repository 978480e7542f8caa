"""An image whose header declares an absurd size is a clear error naming the image and frame, read from the header
alone (nothing is decoded)."""
from __future__ import annotations

import pytest
from PIL import Image

from hqov3d.data.io import MAX_IMAGE_SIDE, image_size_of
from hqov3d.data.kitti import KittiDataset
from hqov3d.errors import DataError
from tests.support.files import FRAME, digest, kitti_copy


def test_absurd_image_header_is_refused(tmp_path, monkeypatch):
    root = kitti_copy(tmp_path)
    image = root / "image_2" / f"{FRAME}.png"
    Image.new("L", (MAX_IMAGE_SIDE + 1, 1)).save(image)  # a tiny file declaring a 20001 px wide image
    before = digest(root)
    monkeypatch.setattr(Image.Image, "load", lambda self: pytest.fail("the image was decoded"))
    with pytest.raises(DataError, match=r"image header declares an absurd size 20001x1 \(sides must lie in "
                                        r"1-20000 px\)") as err:
        KittiDataset(root).load_frame(FRAME)
    assert str(image) in str(err.value) and f"frame {FRAME}" in str(err.value)
    assert digest(root) == before


def test_ordinary_image_header(tmp_path):
    Image.new("RGB", (1600, 900)).save(tmp_path / "ok.jpg")
    assert image_size_of(tmp_path / "ok.jpg") == (1600, 900)
    assert image_size_of(tmp_path / "missing.jpg") is None
