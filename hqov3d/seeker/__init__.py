"""Object Seeker: 2D boxes per camera (from ground truth, a detections file or an open-vocabulary detector) and a
foreground mask per box (the box itself, SAM, or the synthetic world's instance masks)."""
from hqov3d.seeker.factory import check_seeker_files, detections_for_frame, make_mask_source, make_seeker
from hqov3d.seeker.types import Detection2D, SeekerConfig

__all__ = ["Detection2D", "SeekerConfig", "check_seeker_files", "detections_for_frame", "make_mask_source",
           "make_seeker"]
