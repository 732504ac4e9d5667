"""The angles stage live: the paper's angles and link lengths per frame, and their OSC messages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pythonosc.osc_packet import OscPacket

from capd.formats.c3d import read_c3d
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.outputs.osc import SCHEMA_VERSION, FrameEncoder
from capd.processing.paper_angles import RunningLengths
from capd.rig_context import offline_context
from capd.skeleton import load_sdf
from capd.stages.angles import SPEC as ANGLES
from capd.stages.angles import AnglesOptions, JointModel

TAKE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d" / "cmu_85_02.c3d"
needs_data = pytest.mark.skipif(not TAKE.is_file(), reason=f"CMU take not found at {TAKE}")


def test_running_lengths_keep_the_first_measurement_and_refresh_one_median_a_frame() -> None:
    lengths = RunningLengths(2, window=3)
    lengths.update(np.array([np.nan, 0.40]))  # frame 0 refreshes link 0 (unseen): link 1 stands at 0.40
    assert np.isnan(lengths.first[0]) and lengths.robust[1] == pytest.approx(0.40)
    lengths.update(np.array([0.30, 0.50]))  # frame 1 refreshes link 1: median(0.40, 0.50)
    assert np.allclose(lengths.first, [0.30, 0.40])
    assert np.allclose(lengths.robust, [0.30, 0.45])
    lengths.update(np.array([0.31, 0.90]))  # link 0: median(0.30, 0.31)
    lengths.update(np.array([0.32, 0.41]))  # link 1: the window (3) holds 0.50, 0.90, 0.41
    assert np.allclose(lengths.robust, [0.305, 0.50])
    assert np.allclose(lengths.first, [0.30, 0.40])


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
    knee_marker = take.labels.index("Male:LKNE")
    for t in range(80):
        frame = Frame.empty(len(layout), seq=t)
        frame.positions[:], frame.valid[:] = take.positions[t], take.valid[t]
        frame.filled[knee_marker] = t < 5  # filled, not measured: no length estimate may use it
        context.ring.push(frame)  # the pipeline keeps the measured frame before the stages run
        out = stage.process(frame)
    links = out.links
    assert links is not None
    assert np.allclose(links.relative_deg, offline.relative_deg[79], equal_nan=True)
    assert np.allclose(links.absolute_deg, offline.absolute_deg[79], equal_nan=True)
    knee = list(links.names).index("left_shank")
    thigh = list(links.names).index("left_thigh")
    measured = np.ones(lengths.shape, dtype=bool)
    measured[:5, [knee, thigh]] = False
    first = np.array([lengths[np.argmax(measured[:, k]), k] for k in range(lengths.shape[1])])
    assert np.allclose(links.first_length_m, first)
    assert links.first_length_m[knee] == pytest.approx(lengths[5, knee]) != pytest.approx(lengths[0, knee])
    for link in range(lengths.shape[1]):  # refreshed in turn, one link a frame, over the last 50 measured
        last = max(t for t in range(80) if t % lengths.shape[1] == link)
        window = slice(max(0, last - 49), last + 1)
        expected = np.median(lengths[window, link][measured[window, link]])
        assert links.robust_length_m[link] == pytest.approx(expected)
    messages = {}
    for datagram in encoder.datagrams(out, 1, 0.0):
        for item in OscPacket(datagram).messages:
            messages[item.message.address] = list(item.message.params)
    assert messages["/capd/studio/schema"][1] == SCHEMA_VERSION == 3
    sent = messages["/capd/studio/link/left_shank"]
    assert len(sent) == 9
    assert np.allclose(sent[3:6], links.relative_deg[knee], atol=1e-4)
    assert np.allclose(sent[6:9], [links.length_m[knee], first[knee], links.robust_length_m[knee]], atol=1e-6)
    assert len([a for a in messages if "/link/" in a]) == len(skeleton.links)
