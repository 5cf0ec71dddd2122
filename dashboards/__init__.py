"""Rerun blueprints and logging of scenes, boxes and metrics. Submodules import rerun; this file imports nothing."""
