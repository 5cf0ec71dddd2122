"""The paper's VoteNet ablations that need stages of their own: PreEON (pre_suspension.py), FullEON
(full_eon.py), VoteNet + NOCS (nocs.py), and their losses (losses.py). ION needs none: it is
EON-VoteNet's graph with `eon.stages.suspension.InvariantPooling`."""
