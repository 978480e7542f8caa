"""hqov3d: high-quality 3D box pseudo-labels for unannotated classes (HQ-OV3D, AAAI 2026)."""
__version__ = "0.1.0"
