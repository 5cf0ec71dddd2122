"""PointRCNN (Shi et al. 2019, as OpenPCDet v0.3) and EON-PointRCNN: config.py, points.py (stage one),
roi.py (selection, sampling, pooling), refine.py (stage two), loss.py, graph.py."""
