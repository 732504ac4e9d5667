"""The paper's relative angle on real takes: a hand computation, and 180° on a straight limb."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from capd.cli import main
from capd.formats.c3d import read_c3d

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real takes not found at {DATA}")


def _csv(path: Path) -> tuple[str, dict[str, np.ndarray]]:
    lines = path.read_text().splitlines()
    header = "\n".join(line for line in lines if line.startswith("#"))
    rows = list(csv.reader(line for line in lines if not line.startswith("#")))
    columns = {
        name: np.array([float(row[k]) if row[k] else math.nan for row in rows[1:]]) for k, name in enumerate(rows[0])
    }
    return header, columns


def _hand_relative(previous: np.ndarray, joint: np.ndarray, following: np.ndarray, plane: tuple[int, int]) -> float:
    """The paper's definition, written out: acos between the unit vectors from the joint to its
    neighbours, and 360° − α when the triple's signed area is negative."""
    first, second = plane
    p, a, n = (np.array([point[first], point[second]]) for point in (previous, joint, following))
    u, v = (p - a) / np.linalg.norm(p - a), (n - a) / np.linalg.norm(n - a)
    alpha = math.degrees(math.acos(float(np.clip(u @ v, -1.0, 1.0))))
    area = 0.5 * ((a - p)[0] * (n - p)[1] - (a - p)[1] * (n - p)[0])
    return 360.0 - alpha if area < 0 else alpha


@needs_data
def test_relative_angles_match_a_hand_computation_on_real_frames(tmp_path: Path) -> None:
    source = DATA / "c3d" / "cmu_85_02.c3d"
    out = tmp_path / "angles.csv"
    assert main(["angles", str(source), "--sdf", "cmu-41", "-o", str(out)]) == 0
    header, columns = _csv(out)
    assert "straight limb = 180" in header
    take = read_c3d(source)
    index = {label.split(":")[-1]: k for k, label in enumerate(take.labels)}
    planes = {"xy": (0, 1), "yz": (1, 2), "zx": (2, 0)}
    for frame in (0, 200, 455, 809):
        marker = {name: take.positions[frame, index[name]] for name in index}
        hip = 0.55 * marker["LFWT"] + 0.25 * marker["LBWT"] + 0.15 * marker["RFWT"] + 0.05 * marker["RBWT"]
        knee, ankle = marker["LKNE"], marker["LANK"]
        elbow, wrist = marker["LELB"], 0.5 * (marker["LWRA"] + marker["LWRB"])
        for plane, axes in planes.items():
            knee_angle = columns[f"left_shank:rel_{plane}:deg"][frame]
            assert knee_angle == pytest.approx(_hand_relative(hip, knee, ankle, axes), abs=1e-3)
            wrist_angle = columns[f"left_hand:rel_{plane}:deg"][frame]
            assert wrist_angle == pytest.approx(_hand_relative(elbow, wrist, marker["LFIN"], axes), abs=1e-3)


@needs_data
@pytest.mark.parametrize(
    ("file", "sdf", "column", "bound"),
    [
        # A walking trunk is straight: pelvis → spine → chest seen from the side (CMU's markers).
        ("c3d/cmu_85_02.c3d", "cmu-41", "upper_back:rel_zx:deg", 6.0),
        # Bandai's spine chain Hips → Spine → Chest, from the side.
        ("bvh/bandai_walk_normal_002.bvh", "bandai-bvh", "Chest:rel_zx:deg", 4.0),
    ],
)
def test_a_straight_limb_reads_180_degrees(tmp_path: Path, file: str, sdf: str, column: str, bound: float) -> None:
    out = tmp_path / "angles.csv"
    assert main(["angles", str(DATA / file), "--sdf", sdf, "-o", str(out)]) == 0
    values = _csv(out)[1][column]
    values = values[np.isfinite(values)]
    assert len(values) > 20
    assert abs(float(np.median(values)) - 180.0) < bound
    assert float(np.percentile(np.abs(values - 180.0), 90)) < 3 * bound  # noise, never a wrap near 0°/360°
