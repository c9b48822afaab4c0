"""The closed loop with the MOC in a separate ``moc-sim moc-node`` process (``[link] moc = "spawn"``) on
python-can's ``udp_multicast`` transport, against the same run with the MOC in process on the virtual bus.

Bar (issue 23): lock-step telemetry identical to the in-process run's. Checked on the first 3 s of
mars-edl-terminal (the heat shield goes at 1 s; ~20 MOC frames, fixes from the second frame on) with a
fault mix on the MOC's transmit side (latency, jitter, drops, reordering): every dataset and every
attribute of the two telemetry files is equal, except the scenario record's own ``[link]`` transport keys
(``interface``, ``moc``), which say how each run was made. The delivery times the fault mix draws survive
only if the lock-step restores the sender's timestamps (``edl.avionics.wire``), so the receive times in
``fixes`` check that too.
"""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from edl.ground.cache import scenario_bank
from edl.mission import run_scenario
from tests.edl.harness.sim_cases import terminal_scenario

SEED = 20260412
FAULTS = {"latency_ns": 2_000_000, "jitter_ns": 1_000_000, "drop_rate": 0.05, "reorder_rate": 0.1,
          "reorder_delay_ns": 3_000_000}  # fmt: skip
TRANSPORT_KEYS = ("interface", "moc")


@pytest.fixture(scope="module")
def terminal():
    return terminal_scenario()


@pytest.fixture(scope="module")
def bank(terminal):
    return scenario_bank(terminal)  # the regression tests' bank (cached on disk by content hash)


def _contents(path):
    data = {}
    with h5py.File(path, "r") as f:

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                data[name] = obj[()]

        f.visititems(visit)
        attrs = dict(f.attrs)
    sc = json.loads(attrs.pop("scenario_json"))
    return data, attrs, sc


def test_a_spawned_moc_node_over_udp_multicast_gives_the_in_process_telemetry(terminal, bank, tmp_path):
    runs = {}
    for name, link in (("inprocess", {}), ("spawn", {"moc": "spawn", "interface": "udp_multicast"})):
        s = run_scenario(
            terminal,
            seed=SEED,
            bank=bank,
            overrides={"link": {"faults": FAULTS, **link}},
            telemetry=tmp_path / f"{name}.h5",
            max_sim_s=3.0,
        )
        runs[name] = (s, *_contents(tmp_path / f"{name}.h5"))
    (s_in, d_in, a_in, sc_in), (s_sp, d_sp, a_sp, sc_sp) = runs["inprocess"], runs["spawn"]
    assert s_in.fixes_received > 10 and s_in.fixes_used > 0  # the window exercises the MOC and the link
    assert set(d_in) == set(d_sp)
    differ = [k for k in d_in if not np.array_equal(d_in[k], d_sp[k])]
    assert not differ, f"datasets differ between the in-process and the spawned MOC: {differ}"
    assert a_in == a_sp
    assert sc_sp["link"]["moc"] == "spawn" and sc_in["link"].get("moc", "inprocess") == "inprocess"
    for k in TRANSPORT_KEYS:
        sc_in["link"].pop(k, None)
        sc_sp["link"].pop(k, None)
    assert sc_in == sc_sp
    faults = json.loads(a_in["faults"])
    assert any(k.startswith("dropped_random") for k in faults) and any(
        k.startswith("reordered") for k in faults
    )
    # the spawned node's video link carried every frame the loop gave the MOC
    t = s_sp.transport
    assert s_in.transport is None and t["moc"] == "spawn" and t["interface"] == "udp_multicast"
    assert t["video"]["frames_received"] == len(d_sp["frames/t_ns"]) > 10
    assert t["wire"]["received"] > 0 and t["wire"]["own_dropped"] == t["wire"]["sent"]
