"""The fault schedule's syntax. What every fault does to every family is the conformance suite's
(``tests/test_conformance.py``)."""

from __future__ import annotations

import pytest

from capd.simulators.faults import Fault, parse_fault, parse_faults


def test_fault_syntax() -> None:
    assert parse_fault("garbage") == Fault("garbage", 0.0)
    assert parse_fault("silent@2:1.5") == Fault("silent", 2.0, None, 1.5)
    assert parse_fault("silent@2::1.5") == Fault("silent", 2.0, None, 1.5)
    assert parse_fault("unplug@3:2:1") == Fault("unplug", 3.0, "2", 1.0)
    assert parse_fault("baud@1:9600") == Fault("baud", 1.0, "9600", None)
    assert parse_faults("torn@1, reset@2") == [Fault("torn", 1.0), Fault("reset", 2.0)]
    for bad in ("explode@1", "garbage@soon", "unplug@1:left", "baud@1:2:3:4"):
        with pytest.raises(ValueError, match="fault"):
            parse_fault(bad)
