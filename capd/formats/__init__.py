"""File formats capd reads and writes (C3D, BVH, ...), one module each; no processing here."""
