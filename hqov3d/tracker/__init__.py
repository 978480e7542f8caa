"""Track-level pseudo-labels (beyond the paper): proposals of a sequence's frames joined into tracks
(:mod:`.association`), one size and a pose per track (:mod:`.consensus`), the points of all its frames gathered and
the selector run once more on them (:mod:`.accumulation`), every frame's box taken from its track
(:mod:`.sequence`)."""
from hqov3d.tracker.accumulation import SequenceFrame, object_pose, reselect
from hqov3d.tracker.association import Observation, Track, associate
from hqov3d.tracker.config import TrackConfig
from hqov3d.tracker.consensus import TrackModel, track_model
from hqov3d.tracker.sequence import track_sequence

__all__ = ["Observation", "SequenceFrame", "Track", "TrackConfig", "TrackModel", "associate", "object_pose",
           "reselect", "track_model", "track_sequence"]
