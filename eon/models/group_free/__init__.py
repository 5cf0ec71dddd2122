"""Group-Free-3D (Liu et al. 2021) and EON-Liu et al.: config.py, kps.py (candidate sampling),
decoder.py (proposal and transformer decoder in each query's frame), loss.py, graph.py."""
