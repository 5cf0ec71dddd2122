base: procedural_votenet
name: procedural_votenet_nocs
description: "Baseline VoteNet+NOCS (supplement): a NOCS head whose estimated pose refines the heading"
model: {detector: votenet_nocs}
