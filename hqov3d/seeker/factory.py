"""Build the configured seeker and mask source, and run them on a frame."""
from __future__ import annotations

from pathlib import Path

from hqov3d.data.frame import Frame
from hqov3d.errors import DataError
from hqov3d.seeker.types import Detection2D, MaskSource, Seeker, SeekerConfig


def check_seeker_files(cfg: SeekerConfig) -> None:
    """Fail before any work when a file or folder the seeker needs is missing.

    Raises:
        DataError: a missing detections file, detector weights or SAM weights (naming the path).
    """
    needs = {"detections file (--detections)": cfg.detections if cfg.seeker == "file" else None,
             "detector weights (--model-dir)": cfg.model_dir if cfg.seeker in ("grounding-dino", "owlv2") else None,
             "SAM weights (--sam-dir)": cfg.sam_dir if cfg.masks == "sam" else None}
    for what, path in needs.items():
        if path is not None and not Path(path).exists():
            raise DataError(f"{what} does not exist", path)
    if cfg.seeker == "file" and not cfg.detections:
        raise DataError("seeker 'file' needs a detections file (--detections FILE)")
    if cfg.seeker in ("grounding-dino", "owlv2") and not cfg.model_dir:
        raise DataError(f"seeker {cfg.seeker!r} needs local weights (--model-dir DIR); nothing is downloaded")
    if cfg.masks == "sam" and not cfg.sam_dir:
        raise DataError("masks 'sam' need local SAM weights (--sam-dir DIR); nothing is downloaded")


def make_seeker(cfg: SeekerConfig, detections: dict[str, list[dict]] | None = None) -> Seeker:
    """The configured seeker (models load their local weights here, once). ``detections``: the ``file`` seeker's
    records already read (:func:`~hqov3d.seeker.detections_file.load_detections`); None: it reads the file."""
    if cfg.seeker == "gt2d":
        from hqov3d.seeker.gt2d import GroundTruthSeeker

        return GroundTruthSeeker(cfg.min_box_pixels, cfg.gt2d_min_points)
    if cfg.seeker == "file":
        from hqov3d.seeker.detections_file import FileSeeker

        if not cfg.detections:
            raise ValueError("seeker 'file' needs a detections file (--detections FILE)")
        return FileSeeker(Path(cfg.detections), cfg.score_threshold, cfg.min_box_pixels, cfg.skip_invalid,
                          detections)
    from hqov3d.seeker.open_vocabulary import OpenVocabularySeeker

    if not cfg.model_dir:
        raise ValueError(f"seeker {cfg.seeker!r} needs local weights (--model-dir DIR); nothing is downloaded")
    return OpenVocabularySeeker(cfg.seeker, Path(cfg.model_dir), cfg.score_threshold, cfg.text_threshold,
                                cfg.min_box_pixels, cfg.device, cfg.prompts)


def make_mask_source(cfg: SeekerConfig, dataset_root: Path | None = None) -> MaskSource | None:
    """The configured mask source; None for box masks (``dataset_root``: a synthetic world, for oracle masks)."""
    if cfg.masks == "box":
        return None
    if cfg.masks == "oracle":
        from hqov3d.seeker.masks import OracleMasks

        if dataset_root is None:
            raise ValueError("oracle masks need a synthetic dataset root with masks/")
        return OracleMasks(dataset_root)
    from hqov3d.seeker.masks import SamMasks

    if not cfg.sam_dir:
        raise ValueError("masks 'sam' need local SAM weights (--sam-dir DIR); nothing is downloaded")
    return SamMasks(Path(cfg.sam_dir), cfg.device)


def detections_for_frame(seeker: Seeker, masks: MaskSource | None, frame: Frame,
                         classes: dict[str, str]) -> list[Detection2D]:
    """Run the seeker and the mask source on one frame."""
    dets = seeker.detect(frame, classes)
    if masks is not None and dets:
        masks.attach(frame, dets)
    return dets
