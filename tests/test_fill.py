"""Gap filling on a real gap-free take: live and offline fills, flags and counts, and ``capd fill``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import Akima1DInterpolator, CubicSpline, PchipInterpolator
from scipy.spatial.transform import Rotation

from capd.cli import main
from capd.donors import donor_candidates, marker_source
from capd.formats.c3d import MarkerData, read_c3d, write_c3d
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.processing.fill import LiveFiller, fill_offline
from capd.processing.fill_kernels import donor_count
from capd.processing.gaps import AKIMA, PCHIP, SPLINE, interpolate_gap
from capd.processing.rigid import kabsch
from capd.rig_context import offline_context
from capd.ring import Ring
from capd.skeleton import load_sdf
from capd.stages.fill import SPEC as FILL
from capd.stages.fill import FillOptions

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d"
TAKE = DATA / "cmu_85_02.c3d"

pytestmark = pytest.mark.skipif(not TAKE.is_file(), reason=f"gap-free CMU take not found at {TAKE}")


@pytest.fixture(scope="module")
def take() -> MarkerData:
    return read_c3d(TAKE)


@pytest.fixture(scope="module")
def donors(take: MarkerData) -> tuple[list[list[int]], list[list[int]]]:
    skeleton = load_sdf("cmu-41")
    return donor_candidates(skeleton, marker_source(skeleton, None), take.labels)


def _gaps(take: MarkerData, frames: int, count: int, seed: int) -> list[tuple[int, int]]:
    rng = np.random.default_rng(seed)
    margin = max(frames, 12) + 5
    return [
        (int(rng.integers(take.marker_count)), int(rng.integers(margin, take.frame_count - frames - margin)))
        for _ in range(count)
    ]


def _rmse_mm(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((estimate - truth) ** 2, axis=-1)))) * 1e3


def test_donors_come_from_the_link_first(take: MarkerData, donors: tuple[list[list[int]], list[list[int]]]) -> None:
    candidates, peers = donors
    knee = take.index("Male:LKNE")
    assert candidates[knee][0] == take.index("Male:LTHI")
    assert peers[knee] == [take.index("Male:LTHI")]
    assert take.index("Male:LSHN") in candidates[knee]  # the next segment, for whole-link gaps


@pytest.mark.slow
def test_offline_fill_of_100_ms_gaps_is_within_a_few_millimetres(
    take: MarkerData, donors: tuple[list[list[int]], list[list[int]]]
) -> None:
    errors = []
    for marker, start in _gaps(take, 12, 12, seed=3):
        valid = take.valid.copy()
        valid[start : start + 12, marker] = False
        positions, filled, report = fill_offline(take.positions, valid, donors[0], take.rate_hz)
        assert report.found == report.filled == 1
        assert np.array_equal(filled, ~valid)
        assert np.array_equal(positions[valid], take.positions[valid])
        errors.append(_rmse_mm(positions[start : start + 12, marker], take.positions[start : start + 12, marker]))
    assert np.median(errors) < 2.0


@pytest.mark.slow
def test_offline_fill_of_a_whole_link_uses_the_neighbouring_links(
    take: MarkerData, donors: tuple[list[list[int]], list[list[int]]]
) -> None:
    link = [take.index("Male:LTHI"), take.index("Male:LKNE")]
    fill_errors, linear_errors = [], []
    for start in (100, 250, 400, 600):
        valid = take.valid.copy()
        valid[start : start + 60, link] = False
        positions, _, report = fill_offline(take.positions, valid, donors[0], take.rate_hz)
        assert report.filled == 2 and {g.method for g in report.gaps} == {"rigid"}
        truth = take.positions[start : start + 60][:, link]
        linear = np.linspace(take.positions[start - 1][link], take.positions[start + 60][link], 62)[1:-1]
        fill_errors.append(_rmse_mm(positions[start : start + 60][:, link], truth))
        linear_errors.append(_rmse_mm(linear, truth))
    assert np.median(fill_errors) < 50.0
    assert np.median(fill_errors) < 0.5 * np.median(linear_errors)


def test_offline_fill_falls_back_to_spline_and_pca_without_donors(take: MarkerData) -> None:
    no_donors: list[list[int]] = [[] for _ in range(take.marker_count)]
    knee = take.index("Male:LKNE")
    no_donors[knee] = [take.index("Male:LTHI")]  # placed, but the only donor is missing too
    valid = take.valid.copy()
    valid[300:306, [knee, no_donors[knee][0]]] = False
    valid[500:560, knee] = False
    positions, _, report = fill_offline(take.positions, valid, no_donors, take.rate_hz)
    methods = {(g.gap.marker, g.gap.start): g.method for g in report.gaps}
    assert methods[(knee, 300)] == "spline"
    assert methods[(knee, 500)] in {"pattern", "pca"}
    assert (no_donors[knee][0], 300) not in methods  # unplaced channels are not the fill's business
    assert _rmse_mm(positions[300:306, knee], take.positions[300:306, knee]) < 5.0


def test_kabsch_matches_scipy_on_real_marker_sets(take: MarkerData) -> None:
    rng = np.random.default_rng(2)
    for _ in range(40):
        markers = rng.choice(take.marker_count, int(rng.integers(3, 7)), replace=False)
        first, second = rng.choice(take.frame_count, 2, replace=False)
        source, target = take.positions[first, markers], take.positions[second, markers]
        weights = rng.uniform(0.2, 2.0, markers.size)
        rotation, translation = kabsch(source, target, weights)
        share = weights / weights.sum()
        expected, _ = Rotation.align_vectors(target - share @ target, source - share @ source, weights)
        assert np.allclose(rotation, expected.as_matrix(), atol=1e-9)
        assert np.allclose(translation, share @ target - rotation @ (share @ source), atol=1e-12)


def test_kabsch_of_points_on_a_line_is_still_a_rotation_that_maps_them() -> None:
    line = np.outer([0.0, 0.1, 0.25, 0.4], [0.6, 0.0, 0.8])
    turn = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    rotation, translation = kabsch(line, line @ turn.T + [1.0, 2.0, 3.0])
    assert np.allclose(rotation @ rotation.T, np.eye(3)) and np.isclose(np.linalg.det(rotation), 1.0)
    assert np.allclose(line @ rotation.T + translation, line @ turn.T + [1.0, 2.0, 3.0])


def test_donors_on_a_line_take_one_more(take: MarkerData) -> None:
    frame = take.positions[100]
    thigh, knee, shin = take.index("Male:LTHI"), take.index("Male:LKNE"), take.index("Male:LSHN")
    on_a_line = np.stack([frame[knee], frame[knee] + 0.1 * (frame[thigh] - frame[knee]), frame[thigh]])
    assert donor_count(np.vstack([on_a_line, frame[shin]]), 3) == 4
    pelvis = [take.index(f"Male:{name}") for name in ("LFWT", "RFWT", "LBWT", "RBWT")]
    assert donor_count(frame[pelvis], 3) == 3


@pytest.mark.parametrize("method", [SPLINE, AKIMA, PCHIP])
def test_gap_interpolation_matches_scipy_on_a_real_path(take: MarkerData, method: int) -> None:
    reference = {SPLINE: CubicSpline, AKIMA: Akima1DInterpolator, PCHIP: PchipInterpolator}[method]
    knee = take.index("Male:LKNE")
    for start, length, context in ((200, 30, 12), (420, 90, 5), (600, 7, 2)):
        frames = np.r_[start - context : start, start + length : start + length + context].astype(np.float64)
        path = take.positions[frames.astype(int), knee]
        at = np.arange(start, start + length, dtype=np.float64)
        expected = reference(frames, path, axis=0)(at)
        assert np.allclose(interpolate_gap((frames, path), context, at, method), expected, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_live_deformation_models_need_the_measured_history(
    take: MarkerData, donors: tuple[list[list[int]], list[list[int]]]
) -> None:
    knee = take.index("Male:LKNE")
    fitted = []
    for keep in (False, True):
        filler = LiveFiller(donors[0], take.rate_hz, link_peers=donors[1])
        ring = Ring(filler.history_frames + 1, take.marker_count)
        for t in range(200, 400):
            frame = Frame.empty(take.marker_count, seq=t)
            frame.positions = take.positions[t].copy()
            frame.valid = take.valid[t].copy()
            frame.valid[knee] = t < 390
            ring.push(frame)
            filler.step(frame.positions, frame.valid, ring.history(skip=1) if keep else None)
        fitted.append(knee in filler.models)
    assert fitted == [False, True]


def test_a_marker_missing_from_the_start_stays_missing_live(
    take: MarkerData, donors: tuple[list[list[int]], list[list[int]]]
) -> None:
    filler = LiveFiller(donors[0], take.rate_hz, link_peers=donors[1])
    valid = take.valid[0].copy()
    valid[5] = False
    _, filled = filler.step(take.positions[0], valid)
    assert not filled[5]


def test_live_stage_fills_100_ms_gaps_and_marks_them(take: MarkerData) -> None:
    layout = RigLayout("cmu", [Channel(n, ChannelKind.MARKER, "c3d", i) for i, n in enumerate(take.labels)])
    errors = []
    for marker, start in _gaps(take, 12, 6, seed=5):
        context = offline_context(layout, take.rate_hz, load_sdf("cmu-41"), ring_frames=400)
        stage = FILL.build(FillOptions(), context)
        estimates = []
        for t in range(start - 240, start + 12):
            frame = Frame.empty(take.marker_count, seq=t)
            frame.positions = take.positions[t].copy()
            frame.valid = take.valid[t].copy()
            if t >= start:
                frame.valid[marker] = False
                frame.positions[marker] = 0.0
            context.ring.push(frame)
            out = stage.process(frame)
            if t >= start:
                assert out.filled[marker] and out.valid[marker]
                assert out.filled.sum() == 1
                estimates.append(out.positions[marker].copy())
        errors.append(_rmse_mm(np.array(estimates), take.positions[start : start + 12, marker]))
    assert np.median(errors) < 6.0


def test_live_deformation_model_improves_rigid_prediction_on_long_gaps(take: MarkerData) -> None:
    layout = RigLayout("cmu", [Channel(n, ChannelKind.MARKER, "c3d", i) for i, n in enumerate(take.labels)])
    errors: dict[int, list[float]] = {0: [], 4: []}
    for marker, start in _gaps(take, 120, 8, seed=11):
        for neighbours, found in errors.items():
            context = offline_context(layout, take.rate_hz, load_sdf("cmu-41"), ring_frames=400)
            stage = FILL.build(FillOptions(neighbours=neighbours), context)
            estimates = []
            for t in range(max(0, start - 360), start + 120):
                frame = Frame.empty(take.marker_count, seq=t)
                frame.positions = take.positions[t].copy()
                frame.valid = take.valid[t].copy()
                frame.valid[marker] = t < start
                context.ring.push(frame)
                out = stage.process(frame)
                if t >= start:
                    estimates.append(out.positions[marker].copy())
            found.append(_rmse_mm(np.array(estimates), take.positions[start : start + 120, marker]))
    assert np.median(errors[4]) < 25.0
    assert np.median(errors[4]) < np.median(errors[0])


def test_live_extrapolation_gives_up_after_its_limit(take: MarkerData) -> None:
    lonely: list[list[int]] = [[] for _ in range(take.marker_count)]
    lonely[3] = [take.index("Male:LFWT")]  # too few donors: constant velocity only
    filler = LiveFiller(lonely, take.rate_hz, max_extrapolate_s=0.05)
    filled_frames = 0
    for t in range(100, 130):
        valid = take.valid[t].copy()
        if t >= 110:
            valid[3] = False
        _, filled = filler.step(take.positions[t], valid)
        filled_frames += int(filled[3])
    assert filled_frames == 6  # 0.05 s at 120 Hz


def _cut(take: MarkerData, path: Path) -> None:
    valid = take.valid.copy()
    valid[200:230, take.index("Male:LKNE")] = False
    valid[500:512, take.index("Male:RWRA")] = False
    write_c3d(path, take.replace(valid=valid))


@pytest.mark.parametrize("mode", ["offline", "live"])
def test_fill_command_writes_a_marked_file_and_a_summary(
    take: MarkerData, tmp_path: Path, capsys: pytest.CaptureFixture[str], mode: str
) -> None:
    holed = tmp_path / "holed.c3d"
    _cut(take, holed)
    before = holed.read_bytes()
    out = tmp_path / "filled.c3d"
    assert main(["fill", str(holed), "-o", str(out), "--mode", mode, "--sdf", "cmu-41"]) == 0
    assert holed.read_bytes() == before
    assert "2 gaps found, 2 filled, 0 partly filled, 0 left missing; longest 30 frames" in capsys.readouterr().out
    filled = read_c3d(out)
    assert filled.valid.all()
    assert filled.filled.sum() == 42
    assert filled.filled[200:230, take.index("Male:LKNE")].all()


def test_fill_command_refuses_an_existing_output(
    take: MarkerData, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.c3d"
    out.write_bytes(b"keep me")
    assert main(["fill", str(TAKE), "-o", str(out)]) == 2
    assert out.read_bytes() == b"keep me"
    assert "exists already" in capsys.readouterr().err


def test_fill_command_bad_inputs_exit_2_and_leave_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    corrupt = tmp_path / "corrupt.c3d"
    corrupt.write_bytes(TAKE.read_bytes()[:20000])
    bad_sdf = tmp_path / "bad.toml"
    bad_sdf.write_text("[skeleton]\nroot = 'nowhere'\n", encoding="utf-8")
    cases = [
        ["fill", str(corrupt), "-o", str(tmp_path / "a.c3d")],
        ["fill", str(TAKE), "-o", str(tmp_path / "b.c3d"), "--sdf", str(bad_sdf)],
        ["fill", str(TAKE), "-o", str(tmp_path / "c.c3d"), "--sdf", "plug-in-gait"],
    ]
    for argv in cases:
        assert main(argv) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert lines and all(line.startswith("capd:") for line in lines)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "corrupt.c3d"]


def test_angles_command_writes_named_columns(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "angles.csv"
    assert main(["angles", str(TAKE), "--sdf", "cmu-41", "-o", str(out)]) == 0
    every_line = out.read_text(encoding="utf-8").splitlines()
    lines = [line for line in every_line if not line.startswith("#")]
    assert any(line.startswith("# robust link lengths (m): ") for line in every_line if line.startswith("#"))
    header = lines[0].split(",")
    assert header[:2] == ["frame", "time_s"]
    assert "left_knee:Z:deg" in header and "left_thigh:rel_yz:deg" in header and "left_thigh:length:m" in header
    assert len(lines) == 1 + 810
    assert all(len(line.split(",")) == len(header) for line in lines[1:])
