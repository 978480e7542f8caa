"""Helpers the tests share, by topic: ``shared`` (the real data in ../shared and ``need``), ``files`` (copies of it to
corrupt, checksums), ``denoiser`` (the small denoiser configuration), ``scenes`` / ``tracker_scenes`` (hand-built
LiDAR scenes), ``strategies`` (hypothesis), ``tiny_models`` (random-weight 2D models), ``torchrun`` (DDP runs) and
``browser`` (Chromium for the review page). Test modules import from here, never from each other or conftest.py."""
