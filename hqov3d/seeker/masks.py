"""Foreground masks per 2D box: the synthetic world's instance masks (``oracle``) and SAM (``sam``)."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from hqov3d.data.frame import Frame
from hqov3d.data.io import is_ascii_number, read_json
from hqov3d.errors import DataError
from hqov3d.seeker.types import Detection2D

log = logging.getLogger(__name__)


def _mask_values(path: Path, frame: str) -> dict[str, int]:
    """Annotation token -> pixel value, from a mask's ``{"<value>": "<annotation token>"}`` file.

    Raises:
        DataError: missing, not JSON, nested too deeply, not an object or a value that is not an ASCII integer,
            naming the file and the frame.
    """
    values = read_json(path, "instance mask values file", frame)
    if not isinstance(values, dict):
        raise DataError("expected an object of mask value -> annotation token", path, frame)
    bad = [v for v in values if not is_ascii_number(v)]
    if bad:
        raise DataError(f"mask values must be non-negative integers, got {bad[:3]}", path, frame)
    return {ann: int(v) for v, ann in values.items()}


def _crop(image: np.ndarray, box: np.ndarray) -> np.ndarray:
    x0, y0 = int(np.floor(box[0])), int(np.floor(box[1]))
    return image[y0:int(np.ceil(box[3])), x0:int(np.ceil(box[2]))]


class OracleMasks:
    """Instance masks written by ``hqov3d synth`` (``masks/<CAM>/<sample_data_token>.png``).

    A GT2D box takes its own object's mask; any other box takes the instance covering most of its pixels.
    """

    def __init__(self, root: Path):
        self.root = Path(root)

    def attach(self, frame: Frame, detections: list[Detection2D]) -> None:
        tokens = frame.meta.get("camera_tokens")
        if not tokens:
            raise DataError("oracle masks exist only for synthetic nuScenes-layout data (hqov3d synth)",
                            self.root, frame.frame_id)
        ann_tokens = frame.meta.get("ann_tokens", [])
        cache: dict[str, tuple[np.ndarray, dict[str, int]]] = {}
        for det in detections:
            if det.camera not in cache:
                stem = self.root / "masks" / det.camera / tokens[det.camera]
                if not stem.with_suffix(".png").is_file():
                    raise DataError("instance mask does not exist", stem.with_suffix(".png"), frame.frame_id)
                from PIL import Image

                mask = np.asarray(Image.open(stem.with_suffix(".png")))
                values = _mask_values(stem.with_suffix(".json"), frame.frame_id)
                cache[det.camera] = (mask, values)
            mask, values = cache[det.camera]
            crop = _crop(mask, det.box)
            value = None
            if 0 <= det.gt_index < len(ann_tokens):
                value = values.get(ann_tokens[det.gt_index])
            if value is None:
                ids, counts = np.unique(crop[crop > 0], return_counts=True)
                value = int(ids[np.argmax(counts)]) if len(ids) else -1
            det.mask = crop == value


class SamMasks:
    """Segment Anything through transformers (``SamModel`` + ``SamProcessor``) with box prompts, from local weights.

    All boxes of one camera image go through the model in one call; the best of SAM's three masks per box
    (highest predicted IoU) is kept and cropped to the box.
    """

    def __init__(self, weights: Path, device: str = "cpu"):
        from transformers import SamModel, SamProcessor

        if not Path(weights).is_dir():
            raise DataError("SAM weights folder does not exist", weights)
        self.device = device
        self.processor = SamProcessor.from_pretrained(str(weights))
        self.model = SamModel.from_pretrained(str(weights)).to(device).eval()

    def attach(self, frame: Frame, detections: list[Detection2D]) -> None:
        import torch

        by_cam: dict[str, list[Detection2D]] = {}
        for det in detections:
            by_cam.setdefault(det.camera, []).append(det)
        for cam_name, dets in by_cam.items():
            image = frame.camera(cam_name).load_image()
            boxes = [[d.box.tolist() for d in dets]]
            inputs = self.processor(images=image, input_boxes=boxes, return_tensors="pt").to(self.device)
            with torch.no_grad():
                out = self.model(**inputs)
            masks = self.processor.image_processor.post_process_masks(
                out.pred_masks.cpu(), inputs["original_sizes"].cpu(), inputs["reshaped_input_sizes"].cpu())[0]
            best = out.iou_scores[0].argmax(dim=-1).cpu().numpy()  # (num_boxes,)
            for j, det in enumerate(dets):
                full = masks[j, best[j]].numpy().astype(bool)
                det.mask = _crop(full, det.box)
