"""ProceduralIndoor: the embedded default dataset of procedurally generated indoor rooms.

Every scene is built deterministically from ``(split, seed, index)``: a room (floor, walls with
gaps or missing, clutter as background) with 4-12 objects of the ten Scan2CAD classes, each made
of parametric parts (chair = seat + back + legs, bookshelf = open-front frame with shelves, ...).

Views (``view``). "full" (default, ScanNet-like): the surfaces sampled at a fixed density, with
Gaussian sensor noise and the occlusion seen from one point in the room all around. "single" (SUN
RGB-D-like): one frame of a Kinect-like depth camera (57 x 43 degrees, depth 0.4-4.5 m) standing
before a wall and looking into the room at its objects: rays through random pixels of its 640 x 480
image, the first front-facing surface along each, Kinect's depth noise (Nguyen et al. 2012); the
scene is in SUN RGB-D's upright depth frame (origin at the camera, z up, +y its heading), so the
walls stand at the camera's yaw instead of on the axes, and objects are seen from one side, partly.

Object frame: origin on the floor under the object, z up, the object's FRONT (chair seat front,
display screen, shelf opening, bed foot) faces local +x; the box yaw rotates local x into the
scene. Boxes are tight and amodal: the extent of the object's geometry before occlusion; noisy
points are clipped into them, so every foreground point lies inside its box.

Orientation modes: "layout" (chairs face their table, wall objects stand against a wall facing
into the room), "uniform" (any yaw), and the "unusual" split (chairs turned away from tables,
wall objects turned to the wall or sideways).

Room orientation (full view): "aligned" (default) keeps the walls on the axes up to a small uniform jitter
(``room_jitter_degrees``), as ScanNet scans are roughly axis-aligned, so layout objects take yaws
near multiples of 90 degrees; "random" turns the whole room by a uniform yaw, so box yaws take
every value (this rewards scene-level equivariance).

    shapes.py   surface primitives and the object builders of the ten classes
    layout.py   the room, object placement, the full view's occlusion
    camera.py   the single view's depth camera: its pose, ray casting, depth noise, frames
    dataset.py  `ProceduralIndoor`, `RoomFileCache`
"""

from eon.data.synthetic.indoor.dataset import SPLITS, ProceduralIndoor, RoomFileCache

__all__ = ["SPLITS", "ProceduralIndoor", "RoomFileCache"]
