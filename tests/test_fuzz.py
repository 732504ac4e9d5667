"""A bounded fuzz run over every reader: each hostile case ends in success or a clean refusal.

Clean means exit 0, or exit 2 with capd's one-line message naming the file (1 from ``takes
verify`` for a damaged take), never a traceback, never the CLI's safety net, no hang, no output
file left behind, and memory within bounds. The long run with figures is ``bench/fuzz.py``.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings

from tests.fuzz_cases import FORMATS, Case, run_case, warm_up

CASE_LIMIT_S = 20.0  # a hang, not a slow case: the machine is shared and may be loaded
MEMORY_LIMIT_BYTES = 500 * 2**20
EXAMPLES = {"take": 30, "bvh": 25, "asf/amc": 20, "c3d": 15, "toml": 20}  # about 20 s on an idle CI machine


def _check(case: Case) -> None:
    size = sum(len(data) for data in case.files.values())
    outcome = run_case(case, CASE_LIMIT_S)
    assert outcome.clean, f"{case.format} {case.mutation}: {outcome.kind} (exit {outcome.status}): {outcome.message}"
    assert size >= 2**20 or outcome.peak_bytes < MEMORY_LIMIT_BYTES, (
        f"{case.format} {case.mutation}: {outcome.peak_bytes / 2**20:.0f} MB for a {size}-byte input"
    )


@pytest.mark.parametrize("name", sorted(FORMATS))
def test_hostile_files_end_in_success_or_a_clean_refusal(name: str) -> None:
    @settings(
        max_examples=EXAMPLES[name],
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(FORMATS[name]())
    def one(case: Case) -> None:
        _check(case)

    warm_up()
    one()
