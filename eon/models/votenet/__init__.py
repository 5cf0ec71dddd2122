"""VoteNet (Qi et al. 2019) and EON-VoteNet: config.py, voting.py, aggregation.py, graph.py, and the
paper's ablations (ION, PreEON, FullEON, VoteNet+NOCS) in ablations/. The box and seed losses are
`eon.stages.losses` (Group-Free-3D trains the same heads)."""
