"""Filling any marker set: donors found from the take itself, without an SDF, offline and live."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from capd.cli import main
from capd.donors import donor_candidates, marker_source
from capd.formats.c3d import read_c3d, write_c3d
from capd.frame import Frame
from capd.processing.donors import every_other, rank_by_rigidity
from capd.processing.fill import LiveFiller, fill_offline
from capd.ring import Ring
from capd.skeleton import load_sdf

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real takes not found at {DATA}")
TAKE = DATA / "cmu_85_02.c3d"


@needs_data
def test_donors_found_from_the_take_agree_with_the_skeletons_links() -> None:
    take = read_c3d(TAKE)
    found, _ = rank_by_rigidity(take.positions, take.valid)
    skeleton = load_sdf("cmu-41")
    by_links, peers = donor_candidates(skeleton, marker_source(skeleton, None), take.labels)
    agree = [len(set(found[m][:3]) & set(by_links[m][: max(3, len(peers[m]) + 2)])) >= 2 for m in range(41)]
    assert sum(agree) >= 35  # the most rigid partners are, nearly always, on the marker's link or the next
    assert all(len(c) == 10 and m not in c for m, c in enumerate(found))


def test_points_that_are_not_markers_are_neither_filled_nor_donors() -> None:
    positions = np.random.default_rng(0).normal(size=(50, 5, 3))
    valid = np.ones((50, 5), dtype=bool)
    found, _ = rank_by_rigidity(positions, valid, excluded={2})
    assert found[2] == [] and all(2 not in c for c in found)
    live, _ = every_other(5, {2})
    assert live[2] == [] and live[0] == [1, 3, 4]


@needs_data
def test_an_unknown_marker_set_is_filled_within_the_offline_bounds() -> None:
    take = read_c3d(TAKE)
    candidates, _ = rank_by_rigidity(take.positions, take.valid)
    rng = np.random.default_rng(5)
    errors = []
    for _ in range(20):
        marker, start = int(rng.integers(41)), int(rng.integers(40, 750))
        valid = take.valid.copy()
        valid[start : start + 12, marker] = False  # 100 ms
        positions, filled, _ = fill_offline(take.positions, valid, candidates, take.rate_hz)
        assert filled[start : start + 12, marker].all()
        error = np.linalg.norm(
            positions[start : start + 12, marker] - take.positions[start : start + 12, marker], axis=1
        )
        errors.append(np.sqrt(np.mean(error**2)))
    assert np.median(errors) <= 0.8e-3


@needs_data
def test_live_filler_without_an_sdf_ranks_every_marker_itself_within_the_live_bound() -> None:
    take = read_c3d(TAKE)
    candidates, peers = every_other(take.marker_count)
    rng = np.random.default_rng(2)
    errors = []
    for _ in range(30):
        marker, start = int(rng.integers(41)), int(rng.integers(300, 790))
        valid = take.valid.copy()
        valid[start : start + 12, marker] = False  # 100 ms
        filler = LiveFiller(candidates, take.rate_hz, link_peers=peers)
        ring = Ring(filler.history_frames + 1, take.marker_count)  # a rig's ring, as the stage reads it
        frame = Frame.empty(take.marker_count)
        squares = []
        for t in range(start - 240, start + 12):  # two seconds of warm-up, as a running stage has
            frame.positions, frame.valid = take.positions[t], valid[t]
            ring.push(frame)
            positions, filled = filler.step(take.positions[t], valid[t], ring.history(skip=1))
            if t >= start:
                assert filled[marker]
                squares.append(np.sum((positions[marker] - take.positions[t, marker]) ** 2))
        errors.append(np.sqrt(np.mean(squares)))
    assert np.median(errors) <= 4e-3


@needs_data
@pytest.mark.parametrize("mode", ["offline", "live"])
def test_fill_command_fills_a_marker_set_no_sdf_names(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], mode: str
) -> None:
    take = read_c3d(TAKE)
    renamed = take.replace(labels=[f"Q{i:02d}" for i in range(take.marker_count)])  # a lab's own names
    valid = take.valid.copy()
    valid[300:330, 7] = False
    valid[500:520, 30] = False
    holed, out = tmp_path / "qualisys.c3d", tmp_path / "filled.c3d"
    write_c3d(holed, renamed.replace(valid=valid))
    assert main(["fill", str(holed), "-o", str(out), "--mode", mode]) == 0
    assert "2 gaps found, 2 filled, 0 partly filled, 0 left missing" in capsys.readouterr().out
    filled = read_c3d(out)
    assert filled.valid.all() and filled.filled.sum() == 50
    error = np.linalg.norm(filled.positions[300:330, 7] - take.positions[300:330, 7], axis=1)
    assert np.sqrt(np.mean(error**2)) < 10e-3  # a 250 ms gap; linear interpolation is off by ~50 mm


@needs_data
def test_fill_command_names_an_sdf_only_with_source(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fill", str(TAKE), "-o", str(tmp_path / "x.c3d"), "--source", "cmu"]) == 2
    assert "give --sdf too" in capsys.readouterr().err
