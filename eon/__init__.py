"""EON: rotationally equivariant 3D object detection as composable TensorDict graphs.

Importing `eon` is light: open3d, rerun and zenoh are imported only by the modules that use them.
"""

__version__ = "0.1.0"
