"""rcvbench: benchmarking and ablation suite for RCVPose3D (keypoint cascade voting)."""

__version__ = "0.1.0"
