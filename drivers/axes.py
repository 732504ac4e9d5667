"""Device axes and units into capd's, shared by the magnetic trackers' drivers; no protocol, no I/O.

Polhemus and Ascension units report in a right-handed frame with X forward and Z down; capd's
frame has Z up, so positions and rotations are both turned 180° about X at this one boundary.
"""

from __future__ import annotations

from capd import quat


def position_z_up(position: tuple[float, float, float] | None, metres_per_unit: float) -> tuple[float, float, float]:
    """A Z-down position in the unit's length unit, in metres with Z up (the origin if absent)."""
    if position is None:
        return (0.0, 0.0, 0.0)
    x, y, z = position
    return (x * metres_per_unit, -y * metres_per_unit, -z * metres_per_unit)


def rotation_z_up(
    quaternion_wxyz: tuple[float, float, float, float] | None = None,
    euler_zyx_deg: tuple[float, float, float] | None = None,
    matrix: tuple[float, ...] | None = None,  # row-major 3 x 3
) -> quat.Quaternion | None:
    """The rotation a record states (scalar-first quaternion, azimuth-elevation-roll angles or a
    matrix, in the unit's Z-down axes), scalar-last in capd's Z-up axes; None when it states none
    or an all-zero quaternion (no orientation in this record)."""
    if quaternion_wxyz is not None:
        w, x, y, z = quaternion_wxyz
        wire: quat.Quaternion = (x, y, z, w)
    elif matrix is not None:
        wire = quat.from_matrix(matrix)
    elif euler_zyx_deg is not None:
        wire = quat.from_zyx_degrees(*euler_zyx_deg)
    else:
        return None
    try:
        return quat.flip_y_z(quat.normalized(wire))
    except ValueError:
        return None
