"""Takes: capd's own recording format (chunks, writer, reader, recovery, replay); no device code.

``chunks`` encodes and decodes the file's bytes (pure), ``writer`` and ``reader`` do the file
I/O, ``model`` is the in-memory form, ``joints`` the skeleton model and forward kinematics shared
by BVH and ASF/AMC, ``replay`` plays a take (or a C3D/BVH file) as a live frame source, and ``replay_link`` re-delivers
a take's raw device bytes to a real driver (the ``replay://`` link).
"""
