"""Link benchmark (numbers, not a test): sustained fixes per second through the virtual CAN bus (encode, E2E CRC, bus, decode,
GN&C classification), against the raw virtual bus in the same process; and the bus load the message set
puts on a real CAN FD bus at 1000 filter cycles per second with worst-case bit stuffing.

Run: .venv/bin/python benchmarks/bench_link.py [--fixes 50000]
"""

from __future__ import annotations

import argparse
import time

import can

from edl.avionics import FixFrame, GncAdapter, LinkBusConfig, bus_load, default_codec, open_bus

RATES_HZ = {"MOC_FIX": 1000, "MOC_STATUS": 10, "GNC_STATE_HINT": 50, "MOC_CMD": 10}


def raw_bus(n: int) -> float:
    cfg = LinkBusConfig(channel="bench-raw")
    msg = can.Message(arbitration_id=0x100, data=bytes(24), is_fd=True, bitrate_switch=True)
    with open_bus(cfg) as tx, open_bus(cfg) as rx:
        t0 = time.perf_counter()
        for _ in range(n):
            tx.send(msg)
            rx.recv(0)
        return n / (time.perf_counter() - t0)


def link(n: int) -> tuple[float, int]:
    codec = default_codec()
    cfg = LinkBusConfig(channel="bench-link")
    with open_bus(cfg) as tx, open_bus(cfg) as rx:
        gnc = GncAdapter(rx)
        t0 = time.perf_counter()
        for i in range(n):
            t = 1_000_000 * i
            tx.send(
                codec.encode(
                    FixFrame(i & 0xFFFF, i & 0xFFFF, 7, 1.5, -2.25, 12.5, 1, 3, t),
                    timestamp_s=(t + 1_000_000) / 1e9,
                )
            )
            gnc.poll()
        rate = n / (time.perf_counter() - t0)
    return rate, gnc.stats.fixes_accepted


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fixes", type=int, default=50_000)
    n = ap.parse_args().fixes
    # best of 3 for both (this shared VM's speed varies 10-50 % from run to run), interleaved
    base, rate, accepted = 0.0, 0.0, 0
    for _ in range(3):
        base = max(base, raw_bus(n))
        r, accepted = link(n)
        rate = max(rate, r)
    print(f"raw virtual bus        : {base:10.0f} frames/s (24-byte FD frames, send + recv; best of 3)")
    print(f"fixes end to end       : {rate:10.0f} fixes/s  = {rate / base:.2f} x raw bus  (target >= 20000)")
    print(f"  accepted {accepted} of {n}")

    codec = default_codec()
    rates = {name: (hz, codec.messages[name].length) for name, hz in RATES_HZ.items()}
    print("\nbus load at 1000 filter cycles/s (one fix per cycle), worst-case bit stuffing:")
    for label, fd, nom, dat in (
        ("CAN FD 1 Mbit/s / 2 Mbit/s (the stated rate)", True, 1e6, 2e6),
        ("CAN FD 500 kbit/s / 2 Mbit/s", True, 5e5, 2e6),
        ("CAN FD 1 Mbit/s / 5 Mbit/s", True, 1e6, 5e6),
    ):
        lines, total = bus_load(rates, fd=fd, nominal_bps=nom, data_bps=dat)
        print(f"  {label}: total {100 * total:5.1f} %  {'<= 30 % OK' if total <= 0.30 else '> 30 % FAIL'}")
        for line in lines:
            print(
                f"      {line.name:15s} {line.rate_hz:6.0f} Hz x {line.n_bytes:2d} B  {1e6 * line.frame_time_s:6.1f} us  {100 * line.load:5.2f} %"
            )
    _, classic = bus_load({"MOC_FIX as 3 x 8 B": (3000, 8)}, fd=False, nominal_bps=1e6)
    print(
        f"  classic CAN 1 Mbit/s, the 24-byte fix as 3 frames of 8 B: {100 * classic:5.1f} % (fixes alone) > 30 %"
    )


if __name__ == "__main__":
    main()
