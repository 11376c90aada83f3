"""texpose: self-supervised 6D pose learning through neural texture learning (TexPose, CVPR 2023)."""
__version__ = "0.1.0"
