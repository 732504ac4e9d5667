"""Which points of a take a camera can see: a model's computed points (segment frames, joint
centres, centres of mass, points no camera measured) are told from physical markers, on a real
Plug-in Gait trial and on takes without any, where every marker is kept."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capd.formats.c3d import model_outputs, read_c3d
from capd.optical.physical import computed_points, frame_points, physical_markers, unmeasured_points

# Plug-in Gait's full-body markers: what its trial's cameras saw (the other 158 points are outputs).
PLUG_IN_GAIT_MARKERS = [
    "LFHD", "RFHD", "LBHD", "RBHD", "C7", "T10", "CLAV", "STRN", "RBAK", "LSHO", "LELB", "LWRA", "LWRB", "LFIN",
    "RSHO", "RELB", "RWRA", "RWRB", "RFIN", "LASI", "RASI", "LPSI", "RPSI", "LTHI", "LKNE", "LTIB", "LANK", "LHEE",
    "LTOE", "RTHI", "RKNE", "RTIB", "RANK", "RHEE", "RTOE",
]  # fmt: skip


def noisy_markers(frames: int, rng: np.random.Generator) -> np.ndarray:
    """Three skin markers of one body walking about, with 0.2 mm of noise."""
    centre = np.cumsum(rng.normal(0, 0.002, (frames, 1, 3)), axis=0)
    layout = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.12, 0.0]])
    return centre + layout + rng.normal(0, 2e-4, (frames, 3, 3))  # type: ignore[no-any-return]


def test_a_point_computed_from_noisy_markers_is_told_from_them() -> None:
    rng = np.random.default_rng(3)
    frames = 300
    markers = noisy_markers(frames, rng)
    offset = np.array([0.03, 0.02, -0.05])  # a joint centre, rigidly off marker 1
    points = np.concatenate([markers, markers[:, 1:2] + offset, markers[:, 1:2] + 2 * offset], axis=1)
    valid = np.ones((frames, 5), dtype=bool)
    valid[:40, 4] = False  # a computed point need not be there in every frame
    assert computed_points(points, valid) == [3, 4]


def test_a_segment_frame_is_told_from_markers_however_its_legs_stretch() -> None:
    """An origin and three axis points at one distance along perpendicular lines, the distance
    changing with the segment's length (Plug-in Gait's thigh: 393 ± 5 mm), among noisy markers;
    an origin with two axis points only is no frame."""
    rng = np.random.default_rng(5)
    frames = 300
    markers = noisy_markers(frames, rng)
    origin = markers[:, 0] + np.array([0.0, 0.0, -0.2])
    turn = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.02, (frames, 3)), axis=0))
    length = 0.39 + 0.005 * np.sin(np.arange(frames) / 20.0)
    axes = np.stack([turn.apply(axis) * length[:, None] for axis in np.eye(3)], axis=1)
    points = np.concatenate([markers, origin[:, None], origin[:, None] + axes], axis=1)
    valid = np.ones((frames, 7), dtype=bool)
    assert frame_points(points, valid) == {3, 4, 5, 6}
    assert frame_points(np.concatenate([markers, origin[:, None], origin[:, None] + axes[:, :2]], axis=1),
                        valid[:, :6]) == set()  # fmt: skip


def test_points_with_a_zero_residual_everywhere_are_unmeasured_where_the_take_records_residuals() -> None:
    residual = np.full((50, 3), 0.0008)
    residual[:, 2] = 0.0
    residual[10:20, 0] = 0.0  # a gap a processor filled: measured elsewhere
    valid = np.ones((50, 3), dtype=bool)
    assert unmeasured_points(residual, valid) == {2}
    assert unmeasured_points(np.zeros((50, 3)), valid) == set()  # no residuals recorded: says nothing


def test_plug_in_gait_keeps_exactly_its_markers(shared_data: Path) -> None:
    """Every physical marker kept, and every model output dropped: the listed angles, forces,
    moments and powers, the 19 segment frames (76 points, of which 28 axis points are not
    exactly rigid with anything), and the centre of mass and its floor projection."""
    data = read_c3d(shared_data / "c3d" / "PiG_Motion-FlatFoot-Full.c3d")
    kept = [data.labels[i].rsplit(":", 1)[-1] for i in physical_markers(data)]
    assert sorted(kept) == sorted(PLUG_IN_GAIT_MARKERS)
    assert len(model_outputs(data)) == 80


@pytest.mark.parametrize("take", ["cmu_85_02.c3d", "Eb015pr.c3d", "pc_real.c3d", "sgi_int.c3d"])
def test_takes_of_markers_only_keep_every_marker(shared_data: Path, take: str) -> None:
    data = read_c3d(shared_data / "c3d" / take)
    assert len(physical_markers(data)) == data.marker_count - len(model_outputs(data))
