"""Synthetic datasets with exact ground truth: a procedural open3d world (``scene``) and writers in the
exact raw layouts (``kitti``; ``mvsec`` is owned by the MVSEC helper)."""
