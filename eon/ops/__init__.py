"""Point operations: farthest point sampling, ball query, k-NN, 3-NN interpolation, gather.

Every op has a pure torch path (CPU and CUDA, memory bounded by chunking) and, for float32 CPU
tensors, a faster numba/numpy/scipy path picked by ``backend="auto"`` that returns identical indices.
Distances are ``(dx*dx + dy*dy) + dz*dz``, so an exact 90-degree yaw rotation of the scene gives
identical indices.
Under torch.export / torch.compile (`tracing`) "auto" takes the torch path and the checks that
read tensor values (finite coordinates, indices in range) are skipped.
"""

from ._checks import all_finite
from .indexing import gather, gather_by_branch
from .interpolate import three_interpolate
from .neighbors import ball_query, knn
from .sampling import farthest_point_sample
from .tracing import scan_steps, tracing

__all__ = ["farthest_point_sample", "ball_query", "knn", "three_interpolate", "gather", "gather_by_branch",
           "all_finite", "scan_steps", "tracing"]
