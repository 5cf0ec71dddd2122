"""ProceduralStreet: the embedded default outdoor dataset of procedurally generated street scenes.

Every scene is built deterministically from ``(split, seed, index)``: a road (lanes, parking
strips, an optional cross street) on a slightly sloped ground, kerbs and sidewalks, building
blocks along the road with gaps, poles, trees and bushes, and Car / Pedestrian / Cyclist objects
(`KITTI_CLASSES`, symmetry 0) made of convex parts. A 64-ring rotating LiDAR at the origin,
``SENSOR_HEIGHT`` above the ground, casts its rays analytically against the parts, so occlusion,
range-dependent density and the ring structure come out of the geometry.

Frame: the LiDAR's (x forward, y left, z up). Box ``(cx, cy, cz, dx, dy, dz, yaw)``: dx is the
length along the object's heading (a car's front, a pedestrian's face, a bicycle's front wheel
side), yaw CCW about +z. Boxes are tight and amodal (the extent of the parts); noisy returns are
clipped into their box, so every foreground point lies inside it.

Orientations (what makes EON useful outdoors): cars follow the road (parallel or anti-parallel,
a few degrees of noise; some turning at the cross street or angle-parked), cyclists follow it
with a wider spread, pedestrians face any direction.

Point feature: an intensity in [0, 1] (`point_features` [P,1], like KITTI's reflectance), from
a per-part reflectance (lane markings bright, tyres and glass dark) with random variation.

Per object, KITTI difficulty attributes are computed as the devkit would read them from a label
file: the 2D box from projecting the 3D box with a fixed KITTI-like camera (`CALIB`,
`IMAGE_SHAPE`), truncation = fraction of the box outside the image, occlusion level from the
fraction of the rays reaching the object that something else (or the ground) blocks first. They
are served by `ProceduralStreet.frame_annotations` as an `eon.data.readers.kitti.KittiFrame`, so the KITTI
evaluator runs on procedural streets unchanged.

    rig.py      splits, class ids, the LiDAR and camera rig
    objects.py  cars, pedestrians, cyclists as parametric parts
    layout.py   the street and where objects stand
    sensor.py   LiDAR ray casting and the KITTI-style annotations
    dataset.py  `ProceduralStreet`
"""

from eon.data.readers.kitti import IMAGE_SHAPE
from eon.data.synthetic.street.dataset import ProceduralStreet
from eon.data.synthetic.street.layout import StreetLayout, street_layout
from eon.data.synthetic.street.objects import build_object, place_parts
from eon.data.synthetic.street.rig import CALIB, CAR, CYCLIST, PEDESTRIAN, RING_ELEVATIONS_DEG, SENSOR_HEIGHT, SPLITS

__all__ = ["CALIB", "CAR", "CYCLIST", "IMAGE_SHAPE", "PEDESTRIAN", "RING_ELEVATIONS_DEG", "SENSOR_HEIGHT", "SPLITS",
           "ProceduralStreet", "StreetLayout", "build_object", "place_parts", "street_layout"]
