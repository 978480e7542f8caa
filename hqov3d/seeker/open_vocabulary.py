"""Open-vocabulary 2D detectors through transformers: GroundingDINO and OWLv2, from local weights only.

Prompts come from the class names (``traffic_cone`` -> ``traffic cone``) or ``SeekerConfig.prompts``. All cameras of
a frame go through the model as one batch. GroundingDINO's phrases are mapped back to classes by the prompt they
contain; OWLv2 scores every query separately, so its boxes get a per-class non-maximum suppression (IoU 0.5).
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from hqov3d.data.frame import Frame
from hqov3d.errors import DataError
from hqov3d.geometry.iou import nms_2d
from hqov3d.seeker.labels import resolve_label
from hqov3d.seeker.types import Detection2D

log = logging.getLogger(__name__)
MODEL_TYPES = {"grounding-dino": "grounding-dino", "owlv2": "owlv2"}


class OpenVocabularySeeker:
    """GroundingDINO or OWLv2 as the Object Seeker (see module docstring)."""

    def __init__(self, kind: str, weights: Path, score_threshold: float = 0.3, text_threshold: float = 0.25,
                 min_box_pixels: float = 4.0, device: str = "cpu", prompts: dict[str, str] | None = None):
        import torch
        from transformers import AutoConfig, AutoModelForZeroShotObjectDetection, AutoProcessor

        weights = Path(weights)
        if not weights.is_dir():
            raise DataError(f"{kind} weights folder does not exist (weights are never downloaded)", weights)
        model_type = AutoConfig.from_pretrained(str(weights)).model_type
        if model_type != MODEL_TYPES[kind]:
            raise DataError(f"the weights are a {model_type!r} model, not {kind}", weights)
        self.kind, self.device = kind, device
        self.score_threshold, self.text_threshold, self.min_box_pixels = score_threshold, text_threshold, min_box_pixels
        self.prompts = prompts or {}
        self.processor = AutoProcessor.from_pretrained(str(weights))
        self.model = AutoModelForZeroShotObjectDetection.from_pretrained(str(weights)).to(device).eval()
        self._torch = torch
        text_cfg = getattr(self.model.config, "text_config", None)
        self._max_text = getattr(text_cfg, "max_position_embeddings", 16)  # OWL's text encoder has 16 positions

    def _prompt(self, cls: str) -> str:
        return self.prompts.get(cls, cls.replace("_", " ").lower())

    def detect(self, frame: Frame, classes: dict[str, str]) -> list[Detection2D]:
        names, images = [], []
        for name, cam in frame.cameras.items():
            try:
                images.append(cam.load_image())
                names.append(name)
            except DataError as exc:
                log.warning("frame %s: camera %s skipped: %s", frame.frame_id, name, exc)
        if not images:
            return []
        labels = list(classes)
        prompts = [self._prompt(c) for c in labels]
        sizes = [(img.shape[0], img.shape[1]) for img in images]
        with self._torch.no_grad():
            if self.kind == "grounding-dino":
                text = ". ".join(prompts) + "."
                inputs = self.processor(images=images, text=[text] * len(images), return_tensors="pt",
                                        padding=True).to(self.device)
                outputs = self.model(**inputs)
                results = self.processor.post_process_grounded_object_detection(
                    outputs, inputs["input_ids"], threshold=self.score_threshold,
                    text_threshold=self.text_threshold, target_sizes=sizes)
            else:
                queries = [[f"a photo of a {p}" for p in prompts]] * len(images)
                inputs = self.processor(text=queries, images=images, return_tensors="pt", padding="max_length",
                                        truncation=True, max_length=self._max_text).to(self.device)
                outputs = self.model(**inputs)
                results = self.processor.post_process_grounded_object_detection(
                    outputs, threshold=self.score_threshold, target_sizes=sizes, text_labels=queries)
        out: list[Detection2D] = []
        for cam_name, (h, w), res in zip(names, sizes, results):
            boxes = res["boxes"].detach().cpu().numpy().reshape(-1, 4).astype(np.float64)
            scores = res["scores"].detach().cpu().numpy().astype(np.float64)
            if self.kind == "grounding-dino":
                label_idx = np.array([self._match_phrase(t, prompts) for t in res["text_labels"]], dtype=int)
            else:
                label_idx = res["labels"].detach().cpu().numpy().astype(int)
            boxes = np.clip(boxes, 0, [w, h, w, h])
            big = np.minimum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]) >= self.min_box_pixels
            for k in np.unique(label_idx[big & (label_idx >= 0)]):
                sel = np.flatnonzero(big & (label_idx == k))
                keep = sel[nms_2d(boxes[sel], scores[sel], 0.5)] if self.kind == "owlv2" else sel
                for i in keep:
                    out.append(Detection2D(cam_name, boxes[i], float(scores[i]), prompts[k], classes[labels[k]]))
        return out

    @staticmethod
    def _match_phrase(phrase: str, prompts: list[str]) -> int:
        """Index of the prompt a GroundingDINO phrase names (longest contained prompt), else -1."""
        phrase = phrase.lower()
        best = -1
        for i, p in enumerate(prompts):
            if p in phrase and (best < 0 or len(p) > len(prompts[best])):
                best = i
        if best < 0:
            cls = resolve_label(phrase, {p: p for p in prompts})
            best = prompts.index(cls) if cls is not None else -1
        return best
