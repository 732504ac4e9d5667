"""The ASF/AMC reader on its own: units, skeleton layout, finding the ASF, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from capd.errors import FormatError
from capd.formats.asf_amc import find_asf, parse_amc, parse_asf, read_asf_amc

ASF = """:version 1.10
:name test
:units
  mass 1.0
  length 0.45
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name thigh
     direction 0 -1 0
     length 9
     axis 0 0 0 XYZ
    dof rx
    limits (-160.0 20.0)
  end
  begin
     id 2
     name shin
     direction 0 -1 0
     length 9
     axis 0 0 0 XYZ
    dof rx rz
    limits (-10.0 170.0)
           (-20.0 20.0)
  end
:hierarchy
  begin
    root thigh
    thigh shin
  end
"""

AMC = """:FULLY-SPECIFIED
:DEGREES
1
root 0 18 0 0 0 0
thigh 0
shin 0 0
2
root 0 18 0 0 0 0
thigh 90
shin 0 0
"""

UNIT_M = 0.0254 / 0.45


def test_units_rest_pose_and_a_bent_hip_by_forward_kinematics(tmp_path: Path) -> None:
    (tmp_path / "leg.asf").write_text(ASF)
    (tmp_path / "leg_01.amc").write_text(AMC)
    take = read_asf_amc(tmp_path / "leg_01.amc", rate_hz=60.0)
    assert take.header.layout.names == ["root", "thigh", "shin"]
    assert take.header.rate_hz == 60.0
    skeleton = take.header.skeleton
    assert skeleton is not None
    assert skeleton.joints[2].end_site is not None
    positions = take.frames.positions / UNIT_M  # back to ASF units, capd axes (Z up)
    np.testing.assert_allclose(positions[0], [[0, 0, 18], [0, 0, 18], [0, 0, 9]], atol=1e-9)
    # rx +90° about the ASF's X swings the thigh's -Y direction to -Z (ASF) = +Y in capd's axes
    np.testing.assert_allclose(positions[1, 2], [0, 9, 18], atol=1e-9)
    sites = skeleton.end_site_positions(take.frames.positions, take.frames.rotations)
    np.testing.assert_allclose(sites["shin"][1] / UNIT_M, [0, 18, 18], atol=1e-9)


def test_the_asf_is_found_by_the_cmu_naming_or_as_the_only_one(tmp_path: Path) -> None:
    (tmp_path / "leg.asf").write_text(ASF)
    assert find_asf(tmp_path / "leg_01.amc") == tmp_path / "leg.asf"
    assert find_asf(tmp_path / "other.amc") == tmp_path / "leg.asf"
    (tmp_path / "second.asf").write_text(ASF)
    with pytest.raises(FormatError, match="--asf"):
        find_asf(tmp_path / "other.amc")


@pytest.mark.parametrize(
    ("amc", "problem"),
    [
        (AMC.replace("shin 0 0\n2", "2"), "frame 1 lacks shin"),
        (AMC + "3\nroot 0 18 0 0 0 0\n", "the last frame .truncated"),
        (AMC.replace("thigh 90", "thigh ninety"), "line 9"),
        (AMC.replace("thigh 90", "thigh 90 1"), "needs 1 values"),
        (AMC.replace("thigh 90", "knee 90"), "not a moving bone"),
        ("root 1 2 3 4 5 6\n", "before the first frame"),
        (":FULLY-SPECIFIED\n", "no frames"),
    ],
)
def test_bad_amc_motion_names_the_problem(amc: str, problem: str) -> None:
    skeleton = parse_asf(ASF, "leg.asf")
    with pytest.raises(FormatError, match=problem):
        parse_amc(amc, skeleton, "leg.amc")


@pytest.mark.parametrize(
    ("asf", "problem"),
    [
        ("hello", "no :root section"),
        (ASF.replace("    thigh shin", "    thigh foot"), "unknown bone"),
        (ASF.replace("dof rx rz", "dof rx tz"), "rotation dofs only"),
        (ASF.replace("length 9\n     axis 0 0 0 XYZ\n    dof rx rz", "length nine"), "length of shin"),
        (ASF[: ASF.index("  end\n:hierarchy")], "no :hierarchy section"),
        (ASF.replace("    root thigh\n", ""), "outside the hierarchy"),
    ],
)
def test_bad_asf_skeleton_names_the_problem(asf: str, problem: str) -> None:
    with pytest.raises(FormatError, match=problem):
        parse_asf(asf, "leg.asf")
