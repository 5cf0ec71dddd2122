"""The procedural datasets generated on the fly: indoor rooms (indoor.py, the embedded default, with
Scan2CAD's classes) and lidar streets (street.py, KITTI's classes and frame conventions)."""
