"""The long fuzz run over every reader: prints figures, asserts nothing; not a test.

    .venv/bin/python bench/fuzz.py [--cases N] [--formats take,bvh,...] [--limit-s S]

Runs N hostile cases per format (the generators of ``tests/fuzz_cases.py``: takes with valid
CRCs, BVH, ASF/AMC, C3D, TOML configs) through the real command line in this process and prints,
per format, the cases run and the outcomes by class (ok, refused, damaged; and the failures:
traceback, net — the CLI's safety net caught it —, hang, output-left, unclear), then the worst
time and the worst traced memory (tracemalloc: Python and numpy allocations) of any case, with
the input that caused them, and one line per distinct failure. The bounded run in CI is
``tests/test_fuzz.py``.
"""

from __future__ import annotations

import argparse
import importlib
import resource
import sys
import time
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, Phase, given, settings

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the generators live with the tests
fuzz_cases: Any = importlib.import_module("tests.fuzz_cases")


def run_format(name: str, cases: int, limit_s: float, tally: Any) -> None:
    strategy = fuzz_cases.bvh_cases(large=True) if name == "bvh" else fuzz_cases.FORMATS[name]()

    @settings(
        max_examples=cases,
        deadline=None,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(strategy)
    def one(case: Any) -> None:
        tally.add(fuzz_cases.run_case(case, limit_s))

    one()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=500, help="cases per format (default 500)")
    parser.add_argument("--formats", default=",".join(fuzz_cases.FORMATS), help="comma-separated formats")
    parser.add_argument("--limit-s", type=float, default=30.0, help="a case running longer is a hang (default 30)")
    args = parser.parse_args()
    fuzz_cases.warm_up()
    tally = fuzz_cases.Tally()
    started = time.perf_counter()
    for name in args.formats.split(","):
        began = time.perf_counter()
        run_format(name, args.cases, args.limit_s, tally)
        classes = ", ".join(f"{kind} {count}" for kind, count in sorted(tally.classes.get(name, {}).items()))
        print(f"{name:8} {tally.cases.get(name, 0):5} cases in {time.perf_counter() - began:6.1f} s: {classes}")
    total = sum(tally.cases.values())
    failures = len(tally.failures)
    print(f"all      {total:5} cases in {time.perf_counter() - started:6.1f} s: {failures} not clean")
    print(f"worst time:   {tally.worst_s[0]:.2f} s ({tally.worst_s[1]})")
    print(f"worst memory: {tally.worst_bytes[0] / 2**20:.1f} MB traced ({tally.worst_bytes[1]})")
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"process peak RSS: {peak_rss_mb:.0f} MB (all cases, one process)")
    largest = max((sum(len(d) for d in o.case.files.values()) for o in tally.failures), default=0)
    if failures:
        print(f"largest failing input: {largest} bytes")
    seen: set[tuple[str, str]] = set()
    for outcome in tally.failures:
        key = (outcome.kind, outcome.message[:60])
        if key not in seen:
            seen.add(key)
            print(f"  {outcome.kind}: {outcome.case.format} {outcome.case.mutation}: {outcome.message[:200]}")


if __name__ == "__main__":
    main()
