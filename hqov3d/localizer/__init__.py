"""Object Localizer (paper, IMCV): LiDAR points inside each 2D mask, per-point geometry scores, DBSCAN, and the
greedy cluster merge of Algorithm 1 from each of the best few seed clusters (the best-placed box wins)."""
from hqov3d.localizer.dbscan import cluster_labels, eps_components
from hqov3d.localizer.fit import fit_box
from hqov3d.localizer.ground import GroundConfig, GroundModel, split_ground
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
           "cluster_candidates", "cluster_labels", "eps_components", "fit_box", "fits_prior", "fitted_placement",
           "geometry_scores", "localize", "merge_clusters", "size_limit", "split_ground"]
