"""One emulator at a time on the fixed ports: a cross-process lock for whoever starts one.

The emulator binds ur_rtde's hard-coded ports (30004, 29999, 30003) and the F/T port 49152, so
tests and benchmarks that start one take this lock first (an fcntl lock on a file in the
temporary directory, released when the block ends or the process dies).
"""

import contextlib
import fcntl
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

PORT_LOCK = Path(tempfile.gettempdir()) / "ilc_admittance_ur_emulator_ports.lock"


@contextlib.contextmanager
def emulator_port_lock(timeout_s: float = 180.0) -> Iterator[None]:
    """Hold the lock for the block; TimeoutError if another process holds it `timeout_s`."""
    with open(PORT_LOCK, "w") as handle:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise TimeoutError("another process held the UR emulator port lock") from None
                time.sleep(0.1)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
