"""Fixtures of the link tests. Every test fails if it leaves a CAN bus open (as python-can's own
test/conftest.py does for virtual channels); FaultyBus wrappers are checked as well."""

from __future__ import annotations

import pytest
from can.interfaces import virtual

from edl.avionics.faults import open_fault_buses


def leaked_buses() -> list[str]:
    """Descriptions of virtual channels that still have a listener and of FaultyBus not shut down."""
    with virtual.channels_lock:
        leaks = [
            f"virtual channel {ch!r} ({len(queues)} open bus(es))" for ch, queues in virtual.channels.items()
        ]
    leaks += [f"{b.channel_info} not shut down" for b in open_fault_buses()]
    return leaks


@pytest.fixture(autouse=True)
def no_bus_left_open():
    before = leaked_buses()
    assert not before, f"buses were open before the test started: {before}"
    yield
    leaks = leaked_buses()
    if leaks:
        # close them so one leak does not fail every following test, then fail this one
        with virtual.channels_lock:
            queues = [q for qs in virtual.channels.values() for q in qs]
        for b in open_fault_buses():
            b.shutdown()
        with virtual.channels_lock:
            virtual.channels.clear()
        pytest.fail(f"test left CAN bus(es) open: {leaks} ({len(queues)} queue(s)); use `with` or shutdown()")
