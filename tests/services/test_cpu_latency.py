"""The CPU wake-up latency request (services.cpu_latency) against the kernel's own /dev/cpu_dma_latency: the
limit the kernel reports while it is held and after, also after the holder is killed, and `robocell up`'s
option."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time

import pytest

from robocell.commands.exits import EXIT_USAGE
from robocell.lfd.errors import InputError
from robocell.services.cpu_latency import (
    MAX_CPU_LATENCY_US,
    PM_QOS_DEVICE,
    checked_cpu_latency,
    cpu_latency_held,
    current_cpu_latency_us,
)
from robocell.services.zenoh_session import free_tcp_port
from tests.helpers import cpu_latency_exclusive

writable = pytest.mark.skipif(
    not os.access(PM_QOS_DEVICE, os.W_OK), reason=f"{PM_QOS_DEVICE} is not writable by this user"
)
ROBOCELL = [sys.executable, "-m", "robocell.cli"]


@pytest.fixture(autouse=True)
def exclusive():
    """No other test worker holds or reads the system-wide limit meanwhile."""
    with cpu_latency_exclusive():
        yield


def wait_for_limit(value: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while current_cpu_latency_us() != value:
        assert time.monotonic() < deadline, f"the kernel's limit stayed {current_cpu_latency_us()}, not {value}"
        time.sleep(0.05)


@writable
def test_the_kernel_keeps_the_limit_while_it_is_held_and_drops_it_after():
    before = current_cpu_latency_us()
    asked = min(before, 123) if before else 0  # another holder's lower limit wins: the kernel keeps the least
    with cpu_latency_held(123) as held:
        assert held and current_cpu_latency_us() == asked
        with cpu_latency_held(0) as inner:
            assert inner and current_cpu_latency_us() == 0
        assert current_cpu_latency_us() == asked
    assert current_cpu_latency_us() == before


@writable
def test_a_killed_holder_leaves_no_limit_behind():
    before = current_cpu_latency_us()
    if before is not None and before < 77:
        pytest.skip(f"another process holds a lower limit ({before} us)")
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import time\nfrom robocell.services.cpu_latency import cpu_latency_held\n"
            "with cpu_latency_held(77) as held:\n    print(held, flush=True)\n    time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "True"
        assert current_cpu_latency_us() == 77
        holder.send_signal(signal.SIGKILL)
        holder.wait(10)
        wait_for_limit(before)
    finally:
        holder.kill()


def test_no_device_is_a_warning_and_the_cell_runs_without(tmp_path, caplog):
    absent = tmp_path / "cpu_dma_latency"
    with caplog.at_level(logging.WARNING), cpu_latency_held(0, device=absent) as held:
        assert held is False
    assert f"cannot hold the CPU wake-up latency at 0 us ({absent}" in caplog.text
    with cpu_latency_held(None) as held:  # nothing asked, nothing said
        assert held is False


@pytest.mark.parametrize("value", [-1, MAX_CPU_LATENCY_US + 1, 1.5, True, "0"])
def test_a_limit_that_is_not_a_whole_number_of_microseconds_in_range_is_refused_by_name(value):
    with pytest.raises(InputError) as refused:
        checked_cpu_latency(value)
    assert refused.value.field == "--cpu-latency-us" and str(refused.value).startswith("--cpu-latency-us must be")


def test_up_refuses_a_negative_limit_before_starting(tmp_path):
    done = subprocess.run(
        [*ROBOCELL, "up", "--cpu-latency-us", "-5", "--data-dir", str(tmp_path)], capture_output=True, text=True
    )
    assert done.returncode == EXIT_USAGE
    assert "--cpu-latency-us must be in 0..2000000000 microseconds, got -5" in done.stderr
    assert not any(tmp_path.iterdir())  # refused before anything started


@writable
@pytest.mark.slow
def test_up_holds_the_limit_while_the_cell_runs(tmp_path):
    before = current_cpu_latency_us()
    if before is not None and before < 42:
        pytest.skip(f"another process holds a lower limit ({before} us)")
    up = subprocess.Popen(
        [*ROBOCELL, "up", "--port", str(free_tcp_port()), "--data-dir", str(tmp_path), "--cpu-latency-us", "42"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        for line in up.stderr:
            if "CPU wake-up latency" in line:
                assert "limit 42 us held" in line, line
                break
        assert current_cpu_latency_us() == 42
        up.send_signal(signal.SIGINT)
        assert up.wait(30) == 0
        wait_for_limit(before)
    finally:
        up.kill()
