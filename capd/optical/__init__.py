"""Optical reconstruction: camera models, calibration, matching, triangulation, labelling; no I/O.

Cameras follow the OpenCV pinhole convention (x right, y down, z forward in the camera frame;
pixel centres at integer coordinates, origin top-left). The world frame is capd's: metres,
right-handed, Z up.
"""
