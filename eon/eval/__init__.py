"""Evaluation metrics: indoor mAP@0.25/0.5 (VoteNet protocol) and the KITTI protocol.

Submodules are imported on use: ``from eon.eval.indoor import IndoorEvaluator``,
``from eon.eval.kitti import KittiEvaluator``.
"""
