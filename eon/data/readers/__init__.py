"""Readers of the benchmark formats and of a user's own data, each building scenes with
`eon.data.schema.make_scene`: ScanNetV2 + Scan2CAD (scan2cad.py, prepared by prepare.py from the
raw scans), mmdet3d's ScanNet-18 infos (scannet.py), SUN RGB-D (sunrgbd.py), KITTI (kitti.py) and
the user-data layout (custom.py)."""
