from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def tiny_models(tmp_path_factory):
    from tests.support.tiny_models import build_grounding_dino, build_owlv2, build_sam

    root = tmp_path_factory.mktemp("tiny_models")
    return {"owlv2": build_owlv2(root / "owlv2"), "grounding-dino": build_grounding_dino(root / "gdino"),
            "sam": build_sam(root / "sam")}
