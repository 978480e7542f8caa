"""Object Localizer (paper, IMCV): LiDAR points inside each 2D mask, per-point geometry scores, DBSCAN, and the
greedy cluster merge of Algorithm 1 from each of the best few seed clusters (the best-placed box wins)."""
from hqov3d.localizer.dbscan import cluster_labels, eps_components
from hqov3d.localizer.fit import fit_box
from hqov3d.localizer.ground import GroundConfig, GroundModel, split_ground
from hqov3d.localizer.localizer import (
    Clusters,
    Localized,
    LocalizerConfig,
    cluster_candidates,
    fits_prior,
    geometry_scores,
    merge_clusters,
    merge_steps,
    run_merges,
    size_limit,
)
from hqov3d.localizer.seeds import (
    Localization,
    Placement,
    best_placement,
    fitted_placement,
    localize,
    seed_merge_steps,
)

__all__ = ["Clusters", "GroundConfig", "GroundModel", "Localization", "Localized", "LocalizerConfig", "Placement",
           "best_placement", "cluster_candidates", "cluster_labels", "eps_components", "fit_box", "fits_prior",
           "fitted_placement", "geometry_scores", "localize", "merge_clusters", "merge_steps", "run_merges",
           "seed_merge_steps", "size_limit", "split_ground"]
