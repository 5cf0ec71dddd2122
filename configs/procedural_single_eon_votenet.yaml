# The SUN RGB-D-like counterpart of procedural_eon_votenet: the same rooms, model and budget (240
# rooms, 4096 points, 66 epochs), but each scene is one depth frame (data.procedural.view: single):
# a Kinect-like camera (57 x 43 degrees, depth 0.4-4.5 m, Kinect's depth noise) standing before a
# wall, in SUN RGB-D's upright depth frame (origin at the camera, +y its heading), so the walls
# stand at the camera's yaw, not on the axes, and objects are seen from one side, partly.
# Augmentation is VoteNet's for SUN RGB-D, as sunrgbd_eon_votenet: mirror x (flip y would put
# points behind the camera), yaw uniform in +-30 degrees, scale 0.85-1.15. VoteNet samples 20k of
# a SUN RGB-D frame's 50k points; we keep the procedural pair's 4096 of a frame's ~40k for the
# same budget.
base: procedural_eon_votenet
name: procedural_single_eon_votenet
description: EON-VoteNet (KPConv, C_4) on single-view procedural rooms (the SUN RGB-D-like counterpart of procedural_eon_votenet), CPU-sized
data:
  procedural: {view: single}
  augment: {flip: true, flip_y: false, rotate_degrees: 30.0, scale: [0.85, 1.15]}
