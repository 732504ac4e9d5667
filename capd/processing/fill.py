"""Marker gap filling, live (frame by frame) and offline (whole take), on arrays; no SDF, no frames.

Both take, per marker, its donor candidates (column indices, best first: markers of the same
link, then of the links beside it; the SDF glue in ``capd.stages.fill`` builds them) and pick the
most rigid visible donors by the spread of their distance to the marker.

Live (``LiveFiller``): a missing marker is predicted from the rigid motion of its donors since
the last frame it was seen (weighted Kabsch), averaged with a deformation model fitted on the
last seconds of measured frames when the gap opens (its place in the donors' frame as a linear
function of its neighbours' places). For its first ``max_extrapolate_s`` that prediction is
blended with constant velocity, each weighed by how well it carried the marker over the measured
history at that many frames ahead (scored when the gap opens): donors that do not move rigidly
with the marker give way to its own motion. With fewer than three donors it is extrapolated at
constant velocity for at most ``max_extrapolate_s`` and pulled back onto the distances it keeps
to visible markers of its own link (limb-length constraint). Past that it stays missing.

Offline (``fill_offline``): every fill that can serve a gap is computed. With three or more
donors visible over a gap and its borders, the marker's path in the donors' moving frame (local
coordinates) is interpolated across the gap (or, for long gaps, predicted by the deformation
model fitted around the gap and ramped onto both borders) and mapped back: a rigid-body fill
that also follows non-rigid drift; beside it the straight path in that frame. A short gap also
gets a cubic spline and a straight line, a gap with a donor a pattern fill, and fills that
average the noise of the frames either side rather than pass through the nearest two:
least-squares polynomials of the marker's own path, and the point its donors carry, low-passed,
plus such a polynomial of the marker's offset from it. Which of them to trust is measured on the
take itself: the same marker is hidden over stretches of the gap's length nearby where it was
seen (leave one out), every fill refills them, and the gap's fill is the blend of the three
best there, weighted by the inverse square of each one's mean square error (a noisy take
favours the smooth fills, a clean one the rigid fill). Without any of these fills, a low-rank
(PCA) fill, provided the marker is seen in most of the take. Anything else stays missing and is
counted.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from capd.frame import BoolArray, FloatArray
from capd.processing.fill_kernels import (
    DonorSet,
    Model,
    Motion,
    Rates,
    Regression,
    Statistics,
    distance_spread,
    donor_count,
    fit_deformation,
    fit_live_model,
    fit_regression,
    horizon_errors,
    learn,
    local_places,
    predict,
    rank_donors,
    regress,
    warm_up_live,
)
from capd.processing.gaps import (
    AKIMA,
    PCHIP,
    SPLINE,
    Gap,
    IndexArray,
    context_frames,
    find_gaps,
    interpolate_gap,
    linear_fill,
    low_rank_fill,
    pattern_fill,
    spline_fill,
)
from capd.processing.rigid import apply, fit_frames
from capd.ring import History

FillMethod = Literal["rigid", "smooth", "spline", "linear", "pattern", "pca"]

_DONOR_SPREAD_FLOOR_M = 0.5e-3  # a donor never weighs more than one whose distance varies by 0.5 mm


def _donor_weights(spread: FloatArray) -> FloatArray:
    weights: FloatArray = 1.0 / np.maximum(spread, _DONOR_SPREAD_FLOOR_M) ** 2
    return weights


_MODEL_ROWS = 160  # frames an offline deformation model is fitted on, at most
_LIVE_MODEL_ROWS = 128  # the same when a gap opens live: the fit must stay well under a millisecond
_NO_MODEL: Model = (np.zeros(0, dtype=np.intp), np.zeros((0, 3)), np.zeros(3))  # a rigid prediction only
_NO_SHARES = np.zeros((3, 0))  # a live gap without scores to blend by: rigid only
_SCORED_STARTS = 32  # frames of the history a gap's rigid and constant-velocity predictions are scored from
_REGRESSION_STARTS = 64  # frames of the history a gap's regression learns from, at most (all its horizons)
_REGRESSION_RIDGE = 0.1  # per row, on unit features: a second of history gives tens of rows for ~27 weights
# The regression is scored on the newest quarter of the pairs it learns from, left out of its fit,
# the other two on starts spread over the history; its scores still read low, so the blend counts
# its mean square errors four times. On bench/gapfill.py's 100 ms gaps (cmu_85_02 / pc_real every
# marker / pc_real gap-free, median mm): 1×: 3.22 / 4.38 / 6.14, 4×: 3.08 / 3.50 / 5.83, 8×: 3.08 /
# 3.40 / 6.71; without the regression 3.01 / 3.45 / 9.65.
_REGRESSION_DOUBT = 4.0
_LEAST_SHARE = 0.01  # of a prediction worth computing for; under it the blend leaves it out
_RIGID, _CONSTANT, _REGRESSED = 0, 1, 2  # a live gap's predictions, in their blend's rows


@dataclass(frozen=True)
class _DonorSet:
    """A live gap's donors (chosen when it opens), their weights, every usable candidate ranked,
    where the donors were when the marker was last seen (the rigid fit's source), the scores of
    its rigid and constant-velocity predictions on the history at the filler's horizons (2, H;
    empty: none), and per frame into the gap the share of its rigid, constant-velocity and
    regression predictions in the blend (3, F; F = 0: rigid only)."""

    donors: IndexArray
    weights: FloatArray
    ranked: IndexArray
    source: FloatArray
    errors: FloatArray
    shares: FloatArray

    @property
    def donor_set(self) -> DonorSet:
        """As the kernels take it: columns, source places, weights."""
        return self.donors, self.source, self.weights


class LiveFiller:
    """Causal gap filling for one rig of N markers; keeps only the state it needs between frames.

    A gap's deformation model is how its marker sits in its donors' frame, as a linear function
    of where its neighbours sit in that frame, learnt from recent frames where all are seen (a
    rigid-body prediction that also follows the pose-dependent drift of skin markers across
    joints), shifted to meet the last frame the marker was seen in. It learns from the measured
    frames of the last ``history_s`` seconds (read in place from a rig's ring, given to ``step``).
    """

    def __init__(
        self,
        candidates: Sequence[Sequence[int]],
        rate_hz: float,
        *,
        donors: int = 4,
        max_extrapolate_s: float = 0.1,
        stats_halflife_s: float = 4.0,
        link_peers: Sequence[Sequence[int]] | None = None,
        neighbours: int = 4,
        history_s: float = 3.0,
        regressors: int = 8,
    ) -> None:
        count = len(candidates)
        self.neighbours = neighbours
        self.regressors = regressors
        self.regressions: dict[int, tuple[Regression, FloatArray]] = {}  # and the marker's relative velocity
        self.history_frames = round(history_s * rate_hz)
        self.recency_frames = 2.0 * rate_hz  # the deformation model weighs the last two seconds most
        self.models: dict[int, Model] = {}
        self.awaiting_fit: list[int] = []
        self.donor_sets: dict[int, _DonorSet] = {}
        self.candidates = [np.asarray(c, dtype=np.intp) for c in candidates]
        self.link_peers = [np.asarray(p, dtype=np.intp) for p in (link_peers or [[] for _ in range(count)])]
        self.donors = donors
        self.dt = 1.0 / rate_hz
        self.max_extrapolate_frames = round(max_extrapolate_s * rate_hz)
        # Frames ahead a gap's predictions are scored at (1, 2, 4, ... and the last), the shares
        # between them interpolated: a fit per frame ahead would cost a gap's opening frame 0.3 ms.
        doubling = 2 ** np.arange(max(self.max_extrapolate_frames, 1).bit_length())
        self.scored_horizons = np.unique(np.append(doubling[doubling < self.max_extrapolate_frames],
                                                   self.max_extrapolate_frames)).astype(np.intp)  # fmt: skip
        self.alpha = 1.0 - 0.5 ** (self.dt / stats_halflife_s)
        self.pair_seen = np.zeros((count, count), dtype=bool)
        self.pair_frames = np.zeros((count, count), dtype=np.int64)
        self.mean_distance = np.zeros((count, count))
        self.mean_square_distance = np.zeros((count, count))
        self.reference = np.zeros((count, count, 3))  # row m: all markers when m was last seen
        self.reference_valid = np.zeros((count, count), dtype=bool)
        self.last_position = np.zeros((count, 3))
        self.velocity = np.zeros((count, 3))
        self.has_velocity = np.zeros(count, dtype=bool)
        self.frames_missing = np.full(count, np.iinfo(np.int64).max // 2, dtype=np.int64)
        # The kernel updates these arrays in place: they are never rebound.
        self._statistics = Statistics(
            self.mean_distance,
            self.mean_square_distance,
            self.pair_seen,
            self.pair_frames,
            self.reference,
            self.reference_valid,
        )
        self._motion = Motion(self.last_position, self.velocity, self.has_velocity, self.frames_missing)
        self._rates = Rates(alpha=self.alpha, dt=self.dt)
        # The last step's measured positions and valid, and what it returned: for a tracker that
        # predicts from this filler while another (the fill stage) steps it.
        self.last_step: tuple[FloatArray, BoolArray, FloatArray, BoolArray] | None = None
        warm_up_live()

    def spread(self) -> FloatArray:
        """Per marker pair, the running standard deviation of their distance (inf if never seen)."""
        variance = np.maximum(self.mean_square_distance - self.mean_distance**2, 0.0)
        result: FloatArray = np.where(self.pair_seen, np.sqrt(variance), np.inf)
        return result

    def step(
        self, positions: FloatArray, valid: BoolArray, history: History | None = None
    ) -> tuple[FloatArray, BoolArray]:
        """Fill one frame: returns positions with predictions and the mask of filled markers.

        ``history`` holds the measured frames before this one (``Ring.history``). After a gap opens, its deformation
        model is fitted on them: one fit per frame at most, so gaps opening together do not stall
        one frame. Without it, predictions are rigid only.
        """
        positions = np.ascontiguousarray(positions, dtype=np.float64)
        learn(positions, valid, self._rates, self._statistics, self._motion)
        for marker in [m for m in self.donor_sets if valid[m]]:
            del self.donor_sets[marker]
            self.models.pop(marker, None)
            self.regressions.pop(marker, None)
        filled = np.zeros_like(valid)
        missing = np.flatnonzero(~valid)
        if missing.size == 0:
            self.last_step = (positions, valid, positions, filled)
            return positions, filled
        out = positions.copy()
        for marker in missing.tolist():
            if self.candidates[marker].size == 0:
                continue  # a channel the skeleton does not place (a model output, an unlabelled point)
            prediction = self._prediction(marker, positions, valid, history)
            if prediction is not None and self.frames_missing[marker] == 1 and marker in self.donor_sets:
                self.awaiting_fit.append(marker)
            if prediction is not None:
                out[marker] = prediction
                filled[marker] = True
        fitted = self._fit_one(valid, history)
        if fitted is not None and filled[fitted]:  # its models serve from the frame they were fitted on
            prediction = self._prediction(fitted, positions, valid, history)
            if prediction is not None:
                out[fitted] = prediction
        self.last_step = (positions, valid, out, filled)
        return out, filled

    def _prediction(
        self, marker: int, positions: FloatArray, valid: BoolArray, history: History | None
    ) -> FloatArray | None:
        """A missing marker's prediction in this frame (the blend of its donors' rigid motion,
        constant velocity and its regression), or None when nothing predicts it."""
        rigid = self._rigid_prediction(marker, positions, valid, history)
        if rigid is None:
            return self._extrapolate(marker, positions, valid)
        return self._blended(marker, rigid, positions, valid)

    def _fit_one(self, valid: BoolArray, history: History | None) -> int | None:
        """Fit the models of the oldest gap still waiting for them (the deformation model and
        the regression); returns its marker, or None when none was fitted."""
        while self.awaiting_fit:
            marker = self.awaiting_fit.pop(0)
            if valid[marker] or marker not in self.donor_sets or history is None:
                continue
            model = self._fit(marker, history) if self.neighbours > 0 else None
            if model is not None:
                self.models[marker] = model
            self._fit_regression(marker, history)
            return marker
        return None

    def _fit_regression(self, marker: int, history: History) -> None:
        """Learn how the gap's marker moves with its most rigid candidates (``fit_regression``)
        and blend that prediction in by its score beside the other two."""
        chosen = self.donor_sets[marker]
        if self.regressors == 0 or chosen.errors.size == 0:
            return
        markers = np.ascontiguousarray(chosen.ranked[: self.regressors])
        fitted, coefficients, errors, velocity = fit_regression(
            history._replace(kept=min(history.kept, self.history_frames)),
            marker,
            markers,
            self.scored_horizons,
            (_REGRESSION_STARTS, _REGRESSION_RIDGE),
        )
        if not fitted or not np.isfinite(errors).any():
            return
        self.regressions[marker] = ((markers, coefficients), velocity)
        scores = np.vstack([chosen.errors, errors[None] * _REGRESSION_DOUBT])
        self.donor_sets[marker] = replace(chosen, shares=self._shares(scores))

    def _rigid_prediction(
        self, marker: int, positions: FloatArray, valid: BoolArray, history: History | None
    ) -> FloatArray | None:
        """The marker carried by its donors' rigid motion since it was last seen (with its
        deformation model's prediction when it has one), or None with fewer than 3 donors.

        The donors are chosen when the gap opens and kept while they stay in view, so the
        prediction does not jump as rankings shift; a lost donor means choosing again, and
        scoring them again against constant velocity on the ``history`` (``_scores``).
        """
        anchor = self.reference[marker, marker]
        chosen = self.donor_sets.get(marker)
        if chosen is not None:
            model = self.models.get(marker, _NO_MODEL)
            seen, prediction = predict(positions, valid, chosen.donor_set, anchor, model)
            if seen:
                return prediction
        self.models.pop(marker, None)  # fitted for the donors just lost
        ranked, spread, count = rank_donors(marker, self.candidates[marker], valid, self._statistics, self.donors)
        if ranked.size < 3:
            self.donor_sets.pop(marker, None)
            return None
        donors = ranked[:count]
        weights = _donor_weights(spread[:count])
        self.regressions.pop(marker, None)  # learnt on the donors just lost
        errors = self._scores(marker, (donors, weights), history)
        shares = self._shares(errors) if errors.size else _NO_SHARES
        chosen = _DonorSet(donors, weights, ranked, self.reference[marker, donors], errors, shares)
        self.donor_sets[marker] = chosen
        _, prediction = predict(positions, valid, chosen.donor_set, anchor, _NO_MODEL)
        return prediction

    def _scores(self, marker: int, donors: tuple[IndexArray, FloatArray], history: History | None) -> FloatArray:
        """The mean square errors (2, H) of the donors' rigid motion and of constant velocity
        carrying the marker over the measured history at each of ``scored_horizons`` frames
        ahead, or empty without a history that scores both: a marker whose donors do not move
        rigidly with it (none does, or the take is starting and they were ranked on a few
        frames) leans on the other predictions, and one on a rigid cluster does not."""
        if history is None or self.max_extrapolate_frames == 0:
            return _NO_SHARES
        columns, weights = donors
        errors = horizon_errors(
            history._replace(kept=min(history.kept, self.history_frames)),
            marker,
            (columns, self.reference[marker, columns], weights),
            self.scored_horizons,
            _SCORED_STARTS,
        )
        return errors if np.isfinite(errors).all() else _NO_SHARES

    def _shares(self, errors: FloatArray) -> FloatArray:
        """Per prediction (rigid, constant velocity, regression; rows of ``errors`` at the scored
        horizons, a missing row none) and frame into the gap up to ``max_extrapolate_frames``,
        its share of the blend: the inverse square of its mean square error there, normalised."""
        inverse = np.zeros((3, errors.shape[1]))
        inverse[: errors.shape[0]] = 1.0 / np.maximum(errors, 1e-18) ** 2
        inverse /= inverse.sum(axis=0)
        ahead = np.arange(1, self.max_extrapolate_frames + 1)
        return np.stack([np.interp(ahead, self.scored_horizons, row) for row in inverse])

    def _blended(self, marker: int, rigid: FloatArray, positions: FloatArray, valid: BoolArray) -> FloatArray:
        """The rigid prediction blended with constant velocity and the regression by the gap's
        shares of them (each share renormalised over the predictions this frame has)."""
        missing_for = int(self.frames_missing[marker])
        shares = self.donor_sets[marker].shares
        if missing_for > shares.shape[1]:
            return rigid
        share = shares[:, missing_for - 1]
        total = share[_RIGID]
        blend = share[_RIGID] * rigid
        if share[_CONSTANT] >= _LEAST_SHARE:
            guess = self._extrapolate(marker, positions, valid)
            if guess is not None:
                total += share[_CONSTANT]
                blend = blend + share[_CONSTANT] * guess
        learnt = self.regressions.get(marker)
        if learnt is not None and share[_REGRESSED] >= _LEAST_SHARE:
            regression, velocity = learnt
            motion = (self.reference[marker], velocity * missing_for)
            seen, regressed = regress(positions, valid, marker, regression, motion)
            if seen:
                total += share[_REGRESSED]
                blend = blend + share[_REGRESSED] * regressed
        if total < _LEAST_SHARE:
            return rigid
        result: FloatArray = blend / total
        return result

    def _fit(self, marker: int, history: History) -> Model | None:
        """The gap's deformation model (neighbours, linear, constant), or None without the data.

        Two models are fitted, on the nearest neighbours and on the nearer half of them, and
        merged into one (both are linear in the neighbours' places, so the merged model's
        prediction is their average): their errors are loosely correlated, so the average
        beats either on long gaps (bench/gapfill.py)."""
        chosen = self.donor_sets[marker]
        taken = set(chosen.donors.tolist())
        others = np.array([c for c in chosen.ranked.tolist() if c not in taken][: self.neighbours], dtype=np.intp)
        if others.size == 0:
            return None
        fits: list[tuple[FloatArray, FloatArray]] = []
        for count in sorted({others.size, max(1, others.size // 2)}, reverse=True):
            fitted, linear, constant = fit_live_model(
                history._replace(kept=min(history.kept, self.history_frames)),
                marker,
                chosen.donor_set,
                (others[:count], self.reference[marker]),
                (self.recency_frames, _LIVE_MODEL_ROWS),
            )
            if fitted:
                widened = np.zeros((3 * others.size, 3))
                widened[: linear.shape[0]] = linear
                fits.append((widened, constant))
        if not fits:
            return None
        merged = (others, np.mean([f[0] for f in fits], axis=0), np.mean([f[1] for f in fits], axis=0))
        return merged

    def _extrapolate(self, marker: int, positions: FloatArray, valid: BoolArray) -> FloatArray | None:
        missing_for = int(self.frames_missing[marker])
        if not self.has_velocity[marker] or missing_for > self.max_extrapolate_frames:
            return None
        guess = self.last_position[marker] + self.velocity[marker] * self.dt * missing_for
        peers = self.link_peers[marker]
        peers = peers[valid[peers] & self.pair_seen[marker, peers]]
        for _ in range(3):  # pull back onto the link's distances (limb-length constraint)
            for peer in peers:
                offset = guess - positions[peer]
                length = float(np.linalg.norm(offset))
                if length > 1e-9:
                    guess = positions[peer] + offset * (self.mean_distance[marker, peer] / length)
        result: FloatArray = guess
        return result


@dataclass(frozen=True)
class FilledGap:
    """One gap and how it was filled (``method`` None: left missing)."""

    gap: Gap
    method: FillMethod | None


@dataclass
class FillReport:
    """What a fill did: each gap found and its method."""

    gaps: list[FilledGap] = field(default_factory=list)

    @property
    def found(self) -> int:
        return len(self.gaps)

    @property
    def filled(self) -> int:
        return sum(1 for g in self.gaps if g.method is not None)

    def by_method(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for g in self.gaps:
            key = g.method or "missing"
            counts[key] = counts.get(key, 0) + 1
        return counts


@dataclass(frozen=True)
class OfflineFillOptions:
    """Tuning of ``fill_offline`` (lengths in seconds)."""

    donors: int = 4
    spline_max_s: float = 0.15
    akima_max_s: float = 0.4
    neighbours: int = 8
    context_s: float = 0.1
    rigidity_s: float = 2.0
    pca_min_seen: float = 0.5
    max_gap_s: float | None = None
    probes: int = 6  # stretches of the marker's own track the fills of a gap are scored on (0: none)


@dataclass(frozen=True)
class _Frames:
    """``OfflineFillOptions`` in frames at a take's rate, as the fills of one gap use them."""

    donors: int
    context: int
    rigidity: int
    spline_max: int
    akima_max: int
    neighbours: int
    probes: int

    @classmethod
    def of(cls, options: OfflineFillOptions, rate_hz: float) -> _Frames:
        return cls(
            donors=options.donors,
            context=max(2, round(options.context_s * rate_hz)),
            rigidity=round(options.rigidity_s * rate_hz),
            spline_max=round(options.spline_max_s * rate_hz),
            akima_max=round(options.akima_max_s * rate_hz),
            neighbours=options.neighbours,
            probes=options.probes,
        )


def _rigid_window(
    positions: FloatArray,
    valid: BoolArray,
    gap: Gap,
    candidates: IndexArray,
    *,
    donors: int,
    context: int,
    rigidity: int,
    spline_max: int,
    akima_max: int,
    neighbours: int,
) -> FloatArray | None:
    """The local-coordinate rigid fill of one gap, or None with fewer than three donors.

    The marker's path in the donors' frame is a cubic spline across short gaps and an Akima
    interpolant (shape-preserving, no overshoot) across longer ones. Past ``akima_max`` frames,
    a deformation model learnt around the gap (the marker's place in the donors' frame as a
    linear function of its neighbours' places) predicts the path, ramped to meet both borders;
    PCHIP interpolation stands in when too few frames show all of them.
    """
    before, after = context_frames(valid, gap, context)
    if before.size == 0 and after.size == 0:
        return None
    lo = int(before[0]) if before.size else gap.start
    hi = int(after[-1]) + 1 if after.size else gap.end
    reference = int(before[-1]) if before.size else int(after[0])
    frame = _donor_frame(positions, valid, gap, candidates, (lo, hi, reference), donors=donors, rigidity=rigidity)
    if frame is None:
        return None
    chosen, ranked, weights, rotation, translation = frame
    seen = np.concatenate([before, after])
    around = slice(max(0, gap.start - rigidity), min(len(valid), gap.end + rigidity))
    inverse = np.swapaxes(rotation, -1, -2)
    offset = seen - lo
    local = np.einsum("tij,tj->ti", inverse[offset], positions[seen, gap.marker] - translation[offset])
    gap_offset = np.arange(gap.start, gap.end) - lo
    if before.size and after.size:
        modelled = None
        if gap.length > akima_max:
            taken = set(chosen.tolist())
            others = np.array([c for c in ranked.tolist() if c not in taken], dtype=np.intp)
            modelled = _modelled_path(
                positions,
                valid,
                gap,
                around=around,
                donor_set_of_gap=(chosen, others[:neighbours], weights),
                rotation=rotation,
                translation=translation,
                lo=lo,
                borders=(local[before.size - 1], local[before.size], int(before[-1]), int(after[0])),
            )
        if modelled is not None:
            path = modelled
        elif gap.length > spline_max or seen.size >= 4:
            method = SPLINE if gap.length <= spline_max else AKIMA if gap.length <= akima_max else PCHIP
            at = np.arange(gap.start, gap.end, dtype=np.float64)
            path = interpolate_gap((seen.astype(np.float64), local), before.size, at, method)
        else:
            edge = before.size - 1
            fraction = (np.arange(gap.start, gap.end) - seen[edge]) / (seen[edge + 1] - seen[edge])
            path = local[edge] + fraction[:, None] * (local[edge + 1] - local[edge])
    else:
        path = np.broadcast_to(local[-1] if before.size else local[0], (gap.length, 3))
    result: FloatArray = apply(rotation[gap_offset], translation[gap_offset], path)
    return result


def _donor_frame(
    positions: FloatArray,
    valid: BoolArray,
    gap: Gap,
    candidates: IndexArray,
    frames: tuple[int, int, int],
    *,
    donors: int,
    rigidity: int,
) -> tuple[IndexArray, IndexArray, FloatArray, FloatArray, FloatArray] | None:
    """A gap's donors and their moving frame over ``frames`` (first, stop, reference frame), or
    None with fewer than three candidates seen in all of them.

    The donors are the candidates whose distance to the marker varies least over ``rigidity``
    frames around the gap (more of them if they lie near a line). Returns the donors, every
    usable candidate most rigid first, the donors' weights, and the rigid motion (R (T, 3, 3),
    t (T, 3)) from where they were in the reference frame to each frame from first to stop.
    """
    lo, hi, reference = frames
    usable = candidates[valid[lo:hi, candidates].all(axis=0)] if candidates.size else candidates
    if usable.size < 3:
        return None
    around = (max(0, gap.start - rigidity), min(len(valid), gap.end + rigidity))
    spread = distance_spread(positions, valid, gap.marker, usable, around)
    order_all = np.argsort(spread, kind="stable")
    order = order_all[: donor_count(positions[reference, usable[order_all]], donors)]  # more if near a line
    chosen = usable[order]
    weights = _donor_weights(spread[order])
    rotation, translation = fit_frames(positions[reference, chosen], positions[lo:hi], chosen, weights)
    return chosen, usable[order_all], weights, rotation, translation


def _modelled_path(
    positions: FloatArray,
    valid: BoolArray,
    gap: Gap,
    *,
    around: slice,
    donor_set_of_gap: tuple[IndexArray, IndexArray, FloatArray],
    rotation: FloatArray,
    translation: FloatArray,
    lo: int,
    borders: tuple[FloatArray, FloatArray, int, int],
) -> FloatArray | None:
    """The deformation model's path of a gap's marker in the donor frame, or None without data."""
    donors, neighbours, weights = donor_set_of_gap
    first_local, last_local, first, last = borders
    if neighbours.size == 0:
        return None
    frames = np.arange(around.start, around.stop)
    seen = valid[around]
    rows = frames[seen[:, gap.marker] & seen[:, donors].all(1) & seen[:, neighbours].all(1)]
    if rows.size < 4 * (3 * neighbours.size + 1):
        return None
    rows = np.ascontiguousarray(rows[:: max(1, rows.size // _MODEL_ROWS)])  # neighbouring frames add little but cost
    donor_set = (donors, positions[first, donors], weights)
    linear, constant = fit_deformation((positions, rows), gap.marker, donor_set, neighbours, np.ones(rows.size))
    span = slice(gap.start - 1, gap.end + 1)
    local_span = slice(span.start - lo, span.stop - lo)
    donor_frames = (rotation[local_span], translation[local_span])
    predicted = local_places(positions[span], donor_frames, (neighbours, linear, constant))
    start_error = first_local - predicted[0]
    end_error = last_local - predicted[-1]
    fraction = (np.arange(gap.start, gap.end) - first) / (last - first)
    result: FloatArray = predicted[1:-1] + start_error + fraction[:, None] * (end_error - start_error)
    return result


def fill_offline(
    positions: FloatArray,
    valid: BoolArray,
    candidates: Sequence[Sequence[int]],
    rate_hz: float,
    options: OfflineFillOptions | None = None,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[FloatArray, BoolArray, FillReport]:
    """Fill every gap of a take; returns positions, the filled mask and the report.

    Channels with no donor candidates are not the skeleton's markers: they are left alone.
    ``progress(done, total)`` is told after each gap, a long take's fill taking minutes.
    """
    options = options or OfflineFillOptions()
    positions = np.ascontiguousarray(positions, dtype=np.float64)  # the kernels' one array layout
    valid = np.ascontiguousarray(valid, dtype=np.bool_)
    out = positions.copy()
    filled = np.zeros_like(valid)
    report = FillReport()
    settings = _Frames.of(options, rate_hz)
    max_gap = None if options.max_gap_s is None else round(options.max_gap_s * rate_hz)
    candidate_arrays = [np.asarray(c, dtype=np.intp) for c in candidates]
    pending: list[Gap] = []
    placed = np.array([c.size > 0 for c in candidate_arrays], dtype=bool)
    gaps = list(find_gaps(valid))
    for done, gap in enumerate(gaps):
        if progress is not None:
            progress(done, len(gaps))
        if not placed[gap.marker]:
            continue  # a channel the skeleton does not place (a model output, an unlabelled point)
        if max_gap is not None and gap.length > max_gap:
            report.gaps.append(FilledGap(gap, None))
            continue
        values, method = _scored_fill(positions, valid, gap, candidate_arrays[gap.marker], settings)
        if values is None:
            pending.append(gap)
            continue
        out[gap.start : gap.end, gap.marker] = values
        filled[gap.start : gap.end, gap.marker] = True
        report.gaps.append(FilledGap(gap, method))
    if pending:
        seen_share = valid.mean(axis=0)
        imputed = _low_rank_with_ramps(positions, valid, placed, pending)
        for gap in pending:
            if seen_share[gap.marker] < options.pca_min_seen or not np.all(
                np.isfinite(imputed[gap.start : gap.end, gap.marker])
            ):
                report.gaps.append(FilledGap(gap, None))
                continue
            out[gap.start : gap.end, gap.marker] = imputed[gap.start : gap.end, gap.marker]
            filled[gap.start : gap.end, gap.marker] = True
            report.gaps.append(FilledGap(gap, "pca"))
    if progress is not None:
        progress(len(gaps), len(gaps))
    report.gaps.sort(key=lambda g: (g.gap.marker, g.gap.start))
    return out, filled, report


_Fills = dict[str, tuple[FillMethod, FloatArray]]
_BLENDED = 3  # fills a gap's blend takes, the best by their scores on the take itself


def _fills(positions: FloatArray, valid: BoolArray, gap: Gap, candidates: IndexArray, settings: _Frames) -> _Fills:
    """Every fill that can serve ``gap``, by kind, first the one to use when none can be scored."""
    fills: _Fills = {}
    shape = {
        "donors": settings.donors,
        "rigidity": settings.rigidity,
        "spline_max": settings.spline_max,
        "akima_max": settings.akima_max,
        "neighbours": settings.neighbours,
    }
    rigid = _rigid_window(positions, valid, gap, candidates, context=settings.context, **shape)
    if rigid is not None:
        fills["rigid"] = ("rigid", rigid)
    short = gap.length <= settings.spline_max
    spline = spline_fill(positions, valid, gap) if short else None
    if spline is not None:
        fills["spline"] = ("spline", spline)
    pattern, _ = _pattern(positions, valid, gap, candidates) if rigid is None or short else (None, None)
    if pattern is not None:
        fills["pattern"] = ("pattern", pattern)
    if rigid is not None and gap.length <= settings.akima_max:
        # The straight path between the borders' places in the donors' frame: on a noisy take a
        # spline through the borders' noise overshoots, and the straight path does not.
        straight = _rigid_window(positions, valid, gap, candidates, context=1, **shape)
        if straight is not None:
            fills["straight"] = ("rigid", straight)
    elif rigid is not None and settings.neighbours > 0:
        unmodelled = _rigid_window(
            positions, valid, gap, candidates, context=settings.context, **(shape | {"neighbours": 0})
        )
        if unmodelled is not None:
            fills["unmodelled"] = ("rigid", unmodelled)
        fewer = _rigid_window(
            positions,
            valid,
            gap,
            candidates,
            context=settings.context,
            **(shape | {"neighbours": settings.neighbours // 2}),
        )
        if fewer is not None:
            fills["fewer"] = ("rigid", fewer)
    line = linear_fill(positions, gap) if short else None
    if line is not None:
        fills["linear"] = ("linear", line)
    if short:
        fills.update(_smoothed_fills(positions, valid, gap, candidates, settings))
    return fills


# The smoothed fills of a short gap, each a (frames either side beyond half the gap's length,
# degree) of a least-squares polynomial: fewer frames and a higher degree follow faster motion,
# more frames average more noise; the marker's own take scores which one serves (``_probe_errors``).
_OWN_SMOOTHING = ((2, 3), (2, 4), (3, 4))
_CARRIED_SMOOTHING = ((2, 2), (3, 3), (5, 3))  # of the marker's offset from the point its donors carry


def _smoothed_fills(
    positions: FloatArray, valid: BoolArray, gap: Gap, candidates: IndexArray, settings: _Frames
) -> _Fills:
    """Fills of a short gap that average the measurement noise of the frames either side, where
    the spline and the rigid fill pass through the nearest ones (and carry their noise across).

    ``smooth``: least-squares polynomials of the marker's own path over the frames either side
    (no donor noise, no motion inside the gap). With donors, the point they carry (the marker's
    mean place in their moving frame, mapped back frame by frame: the motion inside the gap),
    low-passed by one binomial [1, 2, 1] pass (the donors' own noise is frame to frame), plus a
    least-squares polynomial of the marker's offset from it over the frames either side.
    """
    reach = gap.length // 2 + max(extra for extra, _ in _OWN_SMOOTHING + _CARRIED_SMOOTHING)
    before, after = context_frames(valid, gap, reach)
    if before.size < 2 or after.size < 2:
        return {}
    at = np.arange(gap.start, gap.end)
    fills: _Fills = {}
    for extra, degree in _OWN_SMOOTHING:
        seen = _nearest(before, after, gap.length // 2 + extra)
        if seen.size > degree + 1:
            fills[f"smooth {extra} {degree}"] = ("smooth", _polynomial(seen, positions[seen, gap.marker], at, degree))
    lo, hi = int(before[0]), int(after[-1]) + 1
    frame = _donor_frame(
        positions, valid, gap, candidates, (lo, hi, int(before[-1])), donors=settings.donors, rigidity=settings.rigidity
    )
    if frame is None:
        return fills
    rotation, translation = frame[3], frame[4]
    seen = np.concatenate([before, after])
    local = np.einsum("tji,tj->ti", rotation[seen - lo], positions[seen, gap.marker] - translation[seen - lo])
    carried = _low_pass(apply(rotation, translation, np.broadcast_to(local.mean(axis=0), (hi - lo, 3))), 1)
    for extra, degree in _CARRIED_SMOOTHING:
        seen = _nearest(before, after, gap.length // 2 + extra)
        if seen.size > degree + 1:
            offset = _polynomial(seen, positions[seen, gap.marker] - carried[seen - lo], at, degree)
            fills[f"carried {extra} {degree}"] = ("rigid", carried[at - lo] + offset)
    return fills


def _nearest(before: IndexArray, after: IndexArray, count: int) -> IndexArray:
    """The ``count`` frames of ``before`` nearest the gap and of ``after``, in order."""
    result: IndexArray = np.concatenate([before[-count:], after[:count]])
    return result


def _polynomial(frames: IndexArray, values: FloatArray, at: IndexArray, degree: int) -> FloatArray:
    """The least-squares polynomial of ``degree`` through ``values`` (S, 3) at ``frames`` (S,), read at ``at``."""
    centre = 0.5 * (frames[0] + frames[-1])
    scale = max(0.5 * (frames[-1] - frames[0]), 1.0)
    coefficients, *_ = np.linalg.lstsq(np.vander((frames - centre) / scale, degree + 1), values, rcond=None)
    result: FloatArray = np.vander((at - centre) / scale, degree + 1) @ coefficients
    return result


def _low_pass(path: FloatArray, passes: int) -> FloatArray:
    """``path`` (T, 3) smoothed by ``passes`` of the binomial kernel [1, 2, 1] / 4, its ends held."""
    for _ in range(passes):
        padded = np.concatenate([path[:1], path, path[-1:]])
        path = 0.25 * padded[:-2] + 0.5 * padded[1:-1] + 0.25 * padded[2:]
    return path


def _scored_fill(
    positions: FloatArray, valid: BoolArray, gap: Gap, candidates: IndexArray, settings: _Frames
) -> tuple[FloatArray | None, FillMethod | None]:
    """The fills of ``gap`` blended by how well each refills stretches of the marker's own track
    nearby (hidden one at a time): the ``_BLENDED`` best, weights the inverse square of their mean
    square errors (the many middling fills of a short gap would otherwise outweigh the best one
    together); the method reported is the heaviest. Without a stretch to score on, the first fill."""
    fills = _fills(positions, valid, gap, candidates, settings)
    if not fills:
        return None, None
    if len(fills) == 1:  # nothing to weigh
        method, values = next(iter(fills.values()))
        return values, method
    errors = _probe_errors(positions, valid, gap, candidates, settings, kinds=list(fills))
    if errors is None or not np.isfinite(errors).any():
        method, values = next(iter(fills.values()))
        return values, method
    kept = np.isfinite(errors) & (errors <= np.sort(errors)[min(_BLENDED, errors.size) - 1])
    weights = np.where(kept, 1.0 / np.maximum(errors, 1e-18) ** 2, 0.0)
    weights /= weights.sum()
    kinds = list(fills)
    blend: FloatArray = sum(
        (w * fills[k][1] for k, w in zip(kinds, weights, strict=True) if w > 0), np.zeros((gap.length, 3))
    )
    return blend, fills[kinds[int(np.argmax(weights))]][0]


def _probe_errors(
    positions: FloatArray,
    valid: BoolArray,
    gap: Gap,
    candidates: IndexArray,
    settings: _Frames,
    *,
    kinds: list[str],
) -> FloatArray | None:
    """Per fill kind, the mean square error of refilling ``settings.probes`` stretches of the
    gap's length where its marker was seen (nearest the gap first), or None without one.

    Each stretch is filled on a window of the take around it wide enough for every fill's own
    reach, so the cost does not grow with the take. A kind that cannot fill a stretch scores inf.
    """
    margin = max(settings.context, gap.length // 2 + 5)  # the spline's own context, as Nexus
    starts = _probe_starts(valid[:, gap.marker], gap, settings.probes, margin)
    if not starts:
        return None
    reach = settings.rigidity + margin
    squares = np.zeros(len(kinds))
    for start in starts:
        lo, hi = max(0, start - reach), min(len(valid), start + gap.length + reach)
        window = valid[lo:hi].copy()
        probe = Gap(gap.marker, start - lo, start - lo + gap.length)
        window[probe.start : probe.end, gap.marker] = False
        truth = positions[start : start + gap.length, gap.marker]
        refills = _fills(positions[lo:hi], window, probe, candidates, settings)
        for k, kind in enumerate(kinds):
            if kind in refills:
                squares[k] += float(np.mean(np.sum((refills[kind][1] - truth) ** 2, axis=1)))
            else:
                squares[k] = np.inf
    result: FloatArray = squares / len(starts)
    return result


def _probe_starts(seen: BoolArray, gap: Gap, count: int, margin: int) -> list[int]:
    """Up to ``count`` starts of stretches of ``gap``'s length, seen with ``margin`` frames each
    side (so clear of the gap), alternately before and after it, nearest first."""
    if count <= 0:
        return []
    length = gap.length
    seen_run = np.concatenate([[0], np.cumsum(seen, dtype=np.int64)])
    span = length + 2 * margin

    def clear(start: int) -> bool:
        first, last = start - margin, start + length + margin
        return first >= 0 and last <= len(seen) and int(seen_run[last] - seen_run[first]) == span

    before = gap.start - margin - length  # the stretch whose margin ends where the gap begins
    after = gap.end + margin
    step = max(length, 1)
    starts: list[int] = []
    while len(starts) < count and (before - margin >= 0 or after + length + margin <= len(seen)):
        for start in (before, after):
            if len(starts) < count and clear(start):
                starts.append(start)
        before -= step
        after += step
    return starts


def _low_rank_with_ramps(positions: FloatArray, valid: BoolArray, placed: BoolArray, gaps: Sequence[Gap]) -> FloatArray:
    """The low-rank fill of ``gaps``, shifted by a linear ramp so it meets the data at both borders.

    The regression is also run on the frame before and after each gap (hidden for the purpose):
    its error there is the offset to remove, blended linearly across the gap (Tits et al. 2018).
    """
    hidden = valid.copy()
    for gap in gaps:
        hidden[max(0, gap.start - 1) : gap.end + 1, gap.marker] = False
    columns = np.flatnonzero(placed)
    imputed = np.full(positions.shape, np.nan)
    imputed[:, columns] = low_rank_fill(positions[:, columns], hidden[:, columns])
    imputed[:, columns] = np.where(hidden[:, columns, None], positions[:, columns], imputed[:, columns])
    for gap in gaps:
        marker = gap.marker
        borders = [t for t in (gap.start - 1, gap.end) if 0 <= t < len(valid)]
        if not borders:
            continue
        offsets = [positions[t, marker] - imputed[t, marker] for t in borders]
        first, last = offsets[0], offsets[-1]
        fraction = (np.arange(gap.start, gap.end) - gap.start + 1) / (gap.length + 1)
        imputed[gap.start : gap.end, marker] += first + fraction[:, None] * (last - first)
    return imputed


def _pattern(
    positions: FloatArray, valid: BoolArray, gap: Gap, candidates: IndexArray
) -> tuple[FloatArray | None, FillMethod | None]:
    if gap.start == 0 or gap.end >= len(valid):
        return None, None
    span = slice(gap.start - 1, gap.end + 1)
    for donor in candidates:
        if valid[span, donor].all():
            values = pattern_fill(positions, valid, gap, int(donor))
            if values is not None:
                return values, "pattern"
    return None, None
