"""``planner3d bench readout``: the live read-out's rate, latency and recovery, over a pty and TCP.

A simulated arm streams at the firmware's 50 Hz (``planner3d.readout.simulator``); a
``JointReader`` follows it while ``latest()`` is polled at 100 Hz, as a viewer would. Printed next
to the references: the firmware's 50 Hz, the viewer's 20 Hz need (issue 7), the reader's 0.2 s
staleness limit and its 0.5 s reopen interval.
"""

from __future__ import annotations

import time

import numpy as np

from planner3d.arm.readout_mapping import load_readout_mapping
from planner3d.readout.reader import JointReader, LinkStatus
from planner3d.readout.simulator import SimulatedArm

POLL_S = 0.01
FIRMWARE_RATE_HZ = 50.0
VIEWER_RATE_HZ = 20.0


def run(quick: bool) -> int:
    seconds = 1.0 if quick else 5.0
    mapping = load_readout_mapping()
    print(
        f"readout: simulated arm at {FIRMWARE_RATE_HZ:g} Hz, latest() polled every {1000 * POLL_S:g} ms "
        f"for {seconds:g} s"
    )
    for transport in ("pty", "tcp"):
        with SimulatedArm(mapping, motion=lambda t: 10 * np.sin(2 * np.pi * t / np.array([11, 13, 7, 17, 5]))) as arm:
            port = arm.serve_pty() if transport == "pty" else arm.serve_tcp()
            with JointReader(port, mapping) as reader:
                _report(transport, reader, seconds)
    _report_reconnect(mapping)
    return 0


def _report(transport: str, reader: JointReader, seconds: float) -> None:
    start = time.monotonic()
    first = reader.wait_for(lambda r: r.is_live, 5.0)
    to_live = time.monotonic() - start
    if not first.is_live:
        print(f"  {transport}: never live ({first.message})")
        return
    begin = first.counters.samples
    ages, live = [], 0
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        reading = reader.latest()
        live += reading.is_live
        ages.append(reading.age_s)
        time.sleep(POLL_S)
    end = reader.latest()
    elapsed = time.monotonic() - t0
    rate = (end.counters.samples - begin) / elapsed
    ages_ms = 1000 * np.array(ages)
    print(
        f"  {transport}: live after {1000 * to_live:.0f} ms; {rate:.1f} samples/s (firmware {FIRMWARE_RATE_HZ:g}, "
        f"viewer needs {VIEWER_RATE_HZ:g}); dropped {end.counters.dropped}, bad lines {end.counters.bad_lines}"
    )
    print(
        f"  {transport}: sample age at poll: median {np.median(ages_ms):.1f} ms, "
        f"95% {np.percentile(ages_ms, 95):.1f} ms, "
        f"max {ages_ms.max():.1f} ms (stale after 200 ms); live at {100 * live / len(ages):.1f} % of polls"
    )


def _report_reconnect(mapping) -> None:
    first = SimulatedArm(mapping)
    url = first.serve_tcp()
    port = int(url.rsplit(":", 1)[1])
    with JointReader(url, mapping) as reader:
        reader.wait_for(lambda r: r.is_live, 5.0)
        lost_at = time.monotonic()
        first.close()
        gone = reader.wait_for(lambda r: r.status is LinkStatus.DISCONNECTED, 5.0)
        noticed = time.monotonic() - lost_at
        with SimulatedArm(mapping) as second:
            back_at = time.monotonic()
            second.serve_tcp(port)
            back = reader.wait_for(lambda r: r.is_live, 5.0)
            recovered = time.monotonic() - back_at
    print(
        f"  reconnect (tcp): loss noticed after {1000 * noticed:.0f} ms ({gone.status.value}); "
        f"live again {1000 * recovered:.0f} ms after the board returned ({back.status.value}; reopen every 500 ms)"
    )
