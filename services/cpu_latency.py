"""Hold the CPUs' wake-up latency down while a cell runs: Linux's PM QoS request, ``/dev/cpu_dma_latency``.

A recovery answer crosses three processes and about eight thread hand-offs; each wakes a thread whose core
may have gone idle since the last request. An idle core in a deep idle state takes tens of microseconds to
wake, and on a virtual machine whose idle driver halts the virtual CPU (``haltpoll`` with
``guest_halt_poll_ns=0``, as on robocell's development machine) every wake-up goes through the hypervisor.
While a process keeps ``/dev/cpu_dma_latency`` open with a value written to it, the kernel keeps every CPU out
of idle states slower to leave than that many microseconds; 0 makes idle CPUs poll. The request ends when
the file is closed, also when the process dies. What it costs: idle CPUs spin instead of sleeping (power on
a cell controller; host CPU on a virtual machine). docs/deployment.md ("Low latency") has the figures.
"""

from __future__ import annotations

import contextlib
import logging
import os
import struct
from collections.abc import Iterator
from pathlib import Path

from robocell.lfd.errors import InputError

log = logging.getLogger(__name__)

#: The kernel's CPU wake-up latency request device (PM QoS).
PM_QOS_DEVICE = Path("/dev/cpu_dma_latency")
#: The largest value the kernel takes (microseconds; its default, "no limit", is 2,000,000,000).
MAX_CPU_LATENCY_US = 2_000_000_000


def checked_cpu_latency(microseconds: int | None, field: str = "--cpu-latency-us") -> int | None:
    """``microseconds`` (None: no request) when it is an int in 0..MAX_CPU_LATENCY_US; InputError naming
    ``field`` otherwise."""
    if microseconds is None:
        return None
    if isinstance(microseconds, bool) or not isinstance(microseconds, int):
        raise InputError(
            f"{field} must be a whole number of microseconds, got {microseconds!r}", field=field, value=microseconds
        )
    if not 0 <= microseconds <= MAX_CPU_LATENCY_US:
        raise InputError(
            f"{field} must be in 0..{MAX_CPU_LATENCY_US} microseconds, got {microseconds}",
            field=field,
            value=microseconds,
        )
    return microseconds


def current_cpu_latency_us(device: Path = PM_QOS_DEVICE) -> int | None:
    """The system's CPU wake-up latency limit now (microseconds; the least of every holder's), or None when
    ``device`` cannot be read."""
    try:
        with open(device, "rb") as stream:
            return struct.unpack("i", stream.read(4))[0]
    except (OSError, struct.error):
        return None


@contextlib.contextmanager
def cpu_latency_held(microseconds: int | None, device: Path = PM_QOS_DEVICE) -> Iterator[bool]:
    """Within the block, ask the kernel to keep every CPU out of idle states that take longer than
    ``microseconds`` to wake from (0: idle CPUs poll). Yields whether the request is held: False when
    ``microseconds`` is None (nothing asked), or when ``device`` is missing or not writable by this process
    (logged as a warning: the cell runs, only without the request)."""
    microseconds = checked_cpu_latency(microseconds)
    if microseconds is None:
        yield False
        return
    try:
        fd = os.open(device, os.O_WRONLY)
    except OSError as exc:
        log.warning(
            "cannot hold the CPU wake-up latency at %d us (%s: %s); running without it", microseconds, device, exc
        )
        yield False
        return
    try:
        os.write(fd, struct.pack("i", microseconds))
        yield True
    finally:
        os.close(fd)  # the kernel drops the request with its last open file
