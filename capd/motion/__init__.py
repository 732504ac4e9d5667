"""The motion library: pure operations making motions from motions (an algebra, like CSG for solids); no file I/O.

``clip`` is the motion type and its conversion to and from takes; ``timing`` cuts, resamples and
time-warps; ``filtering`` low-passes and filters by frequency bands; ``joining`` concatenates,
makes transitions and loops with the root aligned on the ground; ``blending`` blends with
weights, by skeleton parts and synchronised by time markers; ``markers`` edits time markers and
their BVH sidecar text; ``analog`` carries a C3D's analog channels through them all; ``recipe``
reads and evaluates a tree of operations. The command line
(``capd motion``) reads and writes the files.
"""
