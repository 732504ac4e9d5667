"""The angles stage live: the paper's angles and link lengths per frame, and their OSC messages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pythonosc.osc_packet import OscPacket

from capd.formats.c3d import read_c3d
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.outputs.osc import SCHEMA_VERSION, FrameEncoder
from capd.rig_context import offline_context
from capd.skeleton import load_sdf
from capd.stages.angles import SPEC as ANGLES
from capd.stages.angles import AnglesOptions, JointModel

TAKE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d" / "cmu_85_02.c3d"
needs_data = pytest.mark.skipif(not TAKE.is_file(), reason=f"CMU take not found at {TAKE}")


@needs_data
def test_the_live_stage_sends_the_paper_angles_and_lengths_the_offline_command_computes() -> None:
    take = read_c3d(TAKE)
    layout = RigLayout("studio", [Channel(n, ChannelKind.MARKER, "c3d", i) for i, n in enumerate(take.labels)])
    skeleton = load_sdf("cmu-41")
    context = offline_context(layout, 120.0, skeleton, sdf="cmu-41", ring_frames=100)
    stage = ANGLES.build(AnglesOptions(length_window=50), context)
    encoder = FrameEncoder(layout, 65000)
    offline = JointModel(skeleton, skeleton.source("c3d"), take.labels).angles(take.positions[:80], take.valid[:80])
    lengths = np.linalg.norm(offline.link_vectors, axis=-1)
    for t in range(80):
        frame = Frame.empty(len(layout), seq=t)
        frame.positions[:], frame.valid[:] = take.positions[t], take.valid[t]
        context.ring.push(frame)  # the pipeline keeps the measured frame before the stages run
        out = stage.process(frame)
    links = out.links
    assert links is not None
    assert np.allclose(links.relative_deg, offline.relative_deg[79], equal_nan=True)
    assert np.allclose(links.absolute_deg, offline.absolute_deg[79], equal_nan=True)
    assert np.allclose(links.first_length_m, lengths[0])
    assert np.allclose(links.robust_length_m, np.median(lengths[30:80], axis=0))
    knee = list(links.names).index("left_shank")
    messages = {}
    for datagram in encoder.datagrams(out, 1, 0.0):
        for item in OscPacket(datagram).messages:
            messages[item.message.address] = list(item.message.params)
    assert messages["/capd/studio/schema"][1] == SCHEMA_VERSION == 3
    sent = messages["/capd/studio/link/left_shank"]
    assert len(sent) == 9
    assert np.allclose(sent[3:6], links.relative_deg[knee], atol=1e-4)
    assert np.allclose(sent[6:9], [links.length_m[knee], lengths[0, knee], links.robust_length_m[knee]], atol=1e-6)
    assert len([a for a in messages if "/link/" in a]) == len(skeleton.links)
