"""One UR emulator user at a time: its ports are fixed, so the tests that start one share a lock."""

import contextlib
import fcntl
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

PORT_LOCK = Path(tempfile.gettempdir()) / "ilc_admittance_ur_emulator_ports.lock"


@contextlib.contextmanager
def port_lock(timeout: float = 180.0) -> Iterator[None]:
    """Hold the emulator port lock (across processes) for the block; fail after `timeout` s."""
    with open(PORT_LOCK, "w") as handle:
        deadline = time.monotonic() + timeout
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    pytest.fail("another process held the UR emulator port lock too long")
                time.sleep(0.1)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
