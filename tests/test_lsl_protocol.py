"""The LSL MoCap layout and the link's packets: pure, no liblsl."""

from __future__ import annotations

import math

import numpy as np
import pytest

from capd.drivers.lifecycle import DeviceStatus
from capd.drivers.lsl import protocol as lp
from capd.drivers.lsl.driver import PacketDecoder
from capd.drivers.lsl.link import predicate
from capd.errors import ConfigError, ProtocolError
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.outputs.lsl import LslOutlet, LslOutputOptions

LAYOUT = RigLayout(
    "rig",
    [
        Channel("head", ChannelKind.SENSOR, "fastrak", 1),
        Channel("LKNE", ChannelKind.MARKER, "cams", 1),
        Channel("hand", ChannelKind.SENSOR, "fastrak", 2),
    ],
)


def frame() -> Frame:
    result = Frame.empty(3, seq=4, t_host_ns=5)
    result.positions[:] = [[0.1, 0.2, 0.3], [1.0, 2.0, 3.0], [-1.0, -2.0, -3.0]]
    result.rotations[:] = [[0.5, 0.5, 0.5, 0.5], [0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]]
    result.valid[:] = [True, True, False]
    result.filled[:] = [False, True, False]
    return result


def info_xml(layout: RigLayout) -> str:
    import xml.etree.ElementTree as ET  # noqa: PLC0415

    info = ET.Element("info")
    for key, value in (
        ("name", "body"),
        ("type", "MoCap"),
        ("channel_count", str(len(lp.rig_channels(layout)))),
        ("nominal_srate", "120"),
        ("channel_format", "float32"),
        ("source_id", "sid"),
        ("hostname", "hostA"),
    ):
        ET.SubElement(info, key).text = value
    info.append(lp.description(layout, "Polhemus", "fastrak", 0.004))
    return ET.tostring(info, encoding="unicode")


def test_a_frame_packs_as_its_channels_describe_and_reads_back() -> None:
    packer = lp.RowPacker(LAYOUT)
    channels = lp.rig_channels(LAYOUT)
    assert packer.width == len(channels) == 9 + 5 + 9
    row = packer.pack(frame(), np.zeros(packer.width, dtype=np.float32))
    by_label = dict(zip([c.label for c in channels], row.tolist(), strict=True))
    assert by_label["head_qA"] == 0.5  # the scalar first, as XDF says
    assert [by_label[f"LKNE_{k}"] for k in ("X", "Y", "Z", "valid", "filled")] == [1.0, 2.0, 3.0, 1.0, 1.0]
    assert all(math.isnan(by_label[f"hand_{k}"]) for k in ("X", "Y", "Z", "qA", "qB", "qC", "qD"))
    assert by_label["hand_valid"] == 0.0
    stream = lp.parse_info(info_xml(LAYOUT))
    assert (stream.name, stream.source_id, stream.hostname, stream.nominal_srate) == ("body", "sid", "hostA", 120.0)
    assert [(o.name, o.kind, o.device, o.device_channel) for o in stream.objects] == [
        ("head", ChannelKind.SENSOR, "fastrak", 1),
        ("LKNE", ChannelKind.MARKER, "cams", 1),
        ("hand", ChannelKind.SENSOR, "fastrak", 2),
    ]
    head, knee, hand = (lp.read_pose(o, row.tolist()) for o in stream.objects)
    assert head.position == pytest.approx((0.1, 0.2, 0.3))
    assert head.orientation == pytest.approx((0.5, 0.5, 0.5, 0.5))
    assert (head.valid, head.filled, knee.filled, knee.orientation) == (True, False, True, None)
    assert not hand.valid


def test_another_apps_stream_is_read_by_its_labels_and_units() -> None:
    # No marker/object tags, millimetres, no confidence: a marker-only optical app's stream.
    channels = "".join(
        f"<channel><label>{m}_{a}</label><type>Position{a}</type><unit>mm</unit></channel>"
        for m in ("RASI", "LASI")
        for a in "XYZ"
    )
    xml = (
        f"<info><name>cams</name><type>MoCap</type><channel_count>6</channel_count>"
        f"<nominal_srate>100</nominal_srate><desc><channels>{channels}</channels></desc></info>"
    )
    stream = lp.parse_info(xml)
    assert [o.name for o in stream.objects] == ["RASI", "LASI"]
    pose = lp.read_pose(stream.objects[1], [0, 0, 0, 1000.0, 2000.0, float("nan")])
    assert pose.position[:2] == pytest.approx((1.0, 2.0))
    assert not pose.valid  # a NaN is a marker the app did not see
    assert stream.objects[0].kind is ChannelKind.MARKER
    with pytest.raises(ProtocolError):
        lp.parse_info("<stream/>")
    with pytest.raises(ProtocolError):
        lp.parse_info("not xml")


def test_packets_decode_after_garbage_and_across_reads() -> None:
    description = lp.encode_description(info_xml(LAYOUT))
    values = np.arange(6, dtype=np.float32).reshape(2, 3)
    samples = lp.encode_samples(np.array([7, 9]), values)
    decoder = PacketDecoder()
    status = DeviceStatus("body", "lsl", "test")
    stream = b"junk" + description + samples
    packets = []
    for start in range(0, len(stream), 5):  # five bytes at a time
        garbage, resyncs = decoder.garbage_bytes, decoder.resyncs
        packets += decoder.feed(stream[start : start + 5])
        status.garbage_bytes += decoder.garbage_bytes - garbage
        status.resyncs += decoder.resyncs - resyncs
    assert status.garbage_bytes == 4 and status.resyncs == 1
    (header,), (first, second) = packets
    assert isinstance(header, lp.DescriptionRecord) and "<name>body</name>" in header.xml
    assert first == lp.SampleRecord(7, (0.0, 1.0, 2.0))
    assert second == lp.SampleRecord(9, (3.0, 4.0, 5.0))


def test_links_name_their_stream() -> None:
    assert predicate("lsl://type=MoCap&name=body") == "type='MoCap' and name='body'"
    assert predicate("lsl://?source_id=capd:a") == "source_id='capd:a' and type='MoCap'"
    with pytest.raises(ConfigError, match="must name the stream"):
        predicate("lsl://type=MoCap")
    with pytest.raises(ConfigError, match="unknown lsl:// key"):
        predicate("lsl://name=a&colour=red")
    with pytest.raises(ConfigError, match="quote"):
        predicate("lsl://name=it's")


def test_the_output_names_a_stable_source_id_and_the_acquisition_system() -> None:
    outlet = LslOutlet(LslOutputOptions(), LAYOUT, clock=None)  # type: ignore[arg-type]  # not opened
    again = LslOutlet(LslOutputOptions(), LAYOUT, clock=None)  # type: ignore[arg-type]
    assert outlet.source_id == again.source_id and outlet.source_id.endswith(":rig:rig")
    outlet.describe([{"name": "a", "family": "fastrak"}, {"name": "b", "family": "flock"}])
    assert outlet.acquisition() == ("Ascension Technology, Polhemus", "fastrak, flock")
