"""Object Localizer (paper, IMCV): LiDAR points inside each 2D mask, per-point geometry scores, DBSCAN, and the
greedy cluster merge of Algorithm 1."""
from hqov3d.localizer.fit import fit_box
from hqov3d.localizer.ground import GroundConfig, GroundModel
from hqov3d.localizer.localizer import (
    Clusters, Localized, LocalizerConfig, cluster_candidates, fits_prior, geometry_scores, localize, merge_clusters,
    size_limit,
)

__all__ = ["Clusters", "cluster_candidates", "merge_clusters", "GroundConfig", "GroundModel", "Localized",
           "LocalizerConfig", "fit_box", "fits_prior", "geometry_scores", "localize", "size_limit"]
