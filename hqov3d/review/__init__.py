"""Reviewing a run's pseudo-labels in a browser (``hqov3d review``): the static page and its per-frame data
(:mod:`hqov3d.review.build`), the local server that saves decisions (:mod:`hqov3d.review.server`) and the decisions
model that ``export --decisions`` and ``evaluate --decisions`` apply (:mod:`hqov3d.review.decisions`)."""
