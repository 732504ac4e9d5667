"""Every link of every shipped SDF gets its angles from the channels its source names."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from capd.formats.c3d import read_c3d
from capd.skeleton import Source, load_sdf, shipped_names
from capd.stages.angles import JointModel

C3D = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d"
needs_data = pytest.mark.skipif(not C3D.is_dir(), reason=f"real takes not found at {C3D}")

# Sensor rigs measure only the segments their sensors ride: a four-sensor rig has no thigh. These
# fail the check (strictly: a rig that gains the sensors must be moved out of this list).
TOO_FEW_SENSORS = {"fastrak-4", "liberty-8", "liberty-16"}


def _channels(source: Source) -> list[str]:
    """Every channel name the source reads."""
    if source.kind == "markers":
        names = {m for estimate in source.joints.values() for m in estimate.markers}
        names |= {p for frame in source.frames.values() for p in (frame.origin, frame.x, frame.y, frame.z)}
        return sorted(names)
    if source.kind == "sensors":
        return list(source.channels)
    return list(source.joint_names)


def _cases() -> list[object]:
    """Every input source of every shipped SDF. A joints source named after another shipped SDF
    maps that skeleton onto this one (retargeting, VMC's bones): test_retarget.py and test_vmc.py
    check those."""
    cases: list[object] = []
    shipped = shipped_names()
    for name in shipped:
        for source, table in load_sdf(name).sources.items():
            if table.kind == "joints" and source in shipped:
                continue
            marks = [pytest.mark.xfail(strict=True, reason="too few sensors")] if name in TOO_FEW_SENSORS else []
            cases.append(pytest.param(name, source, marks=marks, id=f"{name}:{source}"))
    return cases


@pytest.mark.parametrize(("sdf", "source"), _cases())
def test_every_link_has_both_joints_measured(sdf: str, source: str) -> None:
    skeleton = load_sdf(sdf)
    model = JointModel(skeleton, skeleton.sources[source], _channels(skeleton.sources[source]))
    never = [
        link
        for link, (proximal, distal) in zip(model.link_names, model.link_ends, strict=True)
        if not (model.observable[proximal] and model.observable[distal])
    ]
    assert never == [], f"{sdf}: links that never get an angle: {never}"


@needs_data
@pytest.mark.parametrize(
    ("sdf", "file"), [("cmu-41", "cmu_85_02.c3d"), ("plug-in-gait", "PiG_Motion-FlatFoot-Full.c3d")]
)
def test_every_link_gets_angles_on_a_real_take(sdf: str, file: str) -> None:
    take = read_c3d(C3D / file)
    skeleton = load_sdf(sdf)
    model = JointModel(skeleton, skeleton.source(kind="markers"), take.labels)
    angles = model.angles(take.positions, take.valid)
    for link, name in enumerate(model.link_names):
        assert np.isfinite(angles.absolute_deg[:, link]).any(axis=0).sum() >= 2, name
        if model.entering[link] >= 0:
            assert np.isfinite(angles.relative_deg[:, link]).any(axis=0).sum() >= 2, name
    upper_arm = model.link_names.index("left_upper_arm")
    assert np.isfinite(angles.relative_deg[:, upper_arm]).all(axis=1).mean() > 0.5
