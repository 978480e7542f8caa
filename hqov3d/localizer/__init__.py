"""Object Localizer (paper, IMCV): LiDAR points inside each 2D mask, per-point geometry scores, DBSCAN, and the
greedy cluster merge of Algorithm 1 (restarted from the next seed while the placed box projects badly)."""
from hqov3d.localizer.fit import fit_box
from hqov3d.localizer.ground import GroundConfig, GroundModel
from hqov3d.localizer.localizer import (
    Clusters,
    Localization,
    Localized,
    LocalizerConfig,
    Placement,
    cluster_candidates,
    fits_prior,
    fitted_placement,
    geometry_scores,
    localize,
    merge_clusters,
    size_limit,
)

__all__ = ["Clusters", "GroundConfig", "GroundModel", "Localization", "Localized", "LocalizerConfig", "Placement",
           "cluster_candidates", "fit_box", "fits_prior", "fitted_placement", "geometry_scores", "localize",
           "merge_clusters", "size_limit"]
