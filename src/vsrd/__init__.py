"""vsrd: turn 2D instance masks of posed driving videos into 3D car labels (VSRD, CVPR 2024)."""

__version__ = "0.1.0"
