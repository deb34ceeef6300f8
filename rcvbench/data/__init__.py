"""Data stages: BOP reading, synthetic generation, point clouds, keypoints, samples."""
