"""The kernels' warm-ups match the live calls: after a rig's parts are built, its first live frames
(a gap opening, its deformation fit, joint angles, smoothing; an optical rig's labelling) compile
nothing and load nothing.

Counted on numba's own record of the signatures each kernel has (``capd.jit.signature_count``),
so a warm-up that calls a kernel with other argument types than the frame path does fails here.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from capd.clock import FakeClock
from capd.drivers.lifecycle import DeviceStatus
from capd.drivers.trackir.driver import FAMILY as TRACKIR
from capd.formats.c3d import read_c3d
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.jit import signature_count
from capd.optical.assembler import OpticalOptions, build, optical_context
from capd.optical.calibration import save_calibration
from capd.rig_context import offline_context
from capd.simulators import trackir
from capd.skeleton import load_sdf
from capd.stages import run_offline
from capd.stages.angles import SPEC as ANGLES
from capd.stages.angles import AnglesOptions
from capd.stages.fill import SPEC as FILL
from capd.stages.fill import FillOptions, FillStage, live_filler
from capd.stages.smooth import SPEC as SMOOTH
from capd.stages.smooth import SmoothOptions
from tests.conftest import SHARED_DATA

TAKE = SHARED_DATA / "c3d" / "cmu_85_02.c3d"


@pytest.mark.skipif(not TAKE.is_file(), reason=f"CMU take not found at {TAKE}")
def test_the_first_live_frames_of_a_marker_rig_compile_nothing() -> None:
    take = read_c3d(Path(TAKE))
    layout = RigLayout("cmu", [Channel(n, ChannelKind.MARKER, "c3d", i) for i, n in enumerate(take.labels)])
    context = offline_context(layout, take.rate_hz, load_sdf("cmu-41"), sdf="cmu-41")
    stages = [FILL.build(FillOptions(), context), ANGLES.build(AnglesOptions(), context),
              SMOOTH.build(SmoothOptions(), context)]  # fmt: skip
    knee, lonely = take.index("Male:LKNE"), take.index("Male:RFHD")

    def frames() -> list[Frame]:
        made = []
        for t in range(420):
            frame = Frame.empty(take.marker_count, seq=t)
            frame.positions = take.positions[t].copy()
            frame.valid = take.valid[t].copy()
            frame.valid[knee] = t < 400  # a gap opens once the ring holds enough for its fit
            frame.valid[lonely] = t < 405
            made.append(frame)
        return made

    before = signature_count()
    out = list(run_offline(stages, frames(), context))
    assert out[-1].filled[knee] and out[-1].joints is not None
    assert knee in stages[0].filler.models  # type: ignore[attr-defined] # the gap's deformation model was fitted
    assert signature_count() == before, "a live frame compiled (or loaded) a kernel its stage's warm-up missed"
    assert np.isfinite(out[-1].positions[knee]).all()


def test_the_first_live_frames_of_an_optical_rig_compile_nothing(shared_data: Path, tmp_path: Path) -> None:
    take = str(shared_data / "c3d" / "cmu_85_02.c3d")
    volume = trackir.volume_for({"take": take})
    clock = FakeClock()
    cameras = [trackir.TrackIRCamera(volume, i, clock, serial=f"S{i}") for i in range(len(volume.cameras))]
    drivers = [TRACKIR.build(c.name, TRACKIR.options(), clock) for c in volume.cameras]
    status = DeviceStatus("cams", "trackir", "memory")
    calibration = tmp_path / "studio.toml"
    save_calibration(calibration, volume.cameras)
    options = OpticalOptions(calibration=str(calibration), start_pose=take)
    context = optical_context(options, "studio", rate_hz=trackir.RATE_HZ)
    context = replace(context, gap_filler=live_filler(FillOptions(), context))  # the tracker predicts from it
    assembler = build(options, [(c.name, [0]) for c in volume.cameras], context)
    fill = FillStage(FillOptions(), context)
    before = signature_count()
    made = 0
    for k in range(40):
        t_ns = round(k * 1e9 / trackir.RATE_HZ)
        for i, camera in enumerate(cameras):
            for frame in assembler.add(volume.cameras[i].name, drivers[i].decode(camera.frame_at(t_ns), t_ns, status)):
                context.ring.push(frame)
                fill.process(frame)
                made += 1
    assert made == 40
    assert signature_count() == before, "a live frame compiled (or loaded) a kernel the optical warm-up missed"
