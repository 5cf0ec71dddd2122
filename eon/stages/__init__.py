"""The paper's stages, shared by every detector family (TensorDict modules declaring their keys).

    seeds.py        seed extraction: a plain or C_N-equivariant backbone to seed features
    suspension.py   equivariance suspension: orientation hypothesis g~, foreground, invariant feature
    orientation.py  the orientation of a group of seeds (mode of their g~, ties that rotate)
    proposal.py     box head in the object frame (VoteNet's; Group-Free-3D's proposals use it too)
    resumption.py   object-frame boxes back into the scene frame
    postprocess.py  scene-frame proposals to detections (NMS)
    losses.py       the box losses of the object-frame head and EON's seed losses

The plain layers they wrap are in `eon.nn`; these wrappers are the only code that knows keys.
"""
