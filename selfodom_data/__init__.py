"""selfodom_data: KITTI raw / MVSEC -> windowed zarr shards with LIDAR-scaled pseudo depth labels."""

__version__ = "0.1.0"
