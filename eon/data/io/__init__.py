"""File I/O shared by the readers: point-cloud files (pointcloud.py) and pickles read without
executing code (safe_pickle.py)."""
