"""One emulator at a time on an address's fixed ports: a cross-process lock for whoever starts one.

The emulator binds ur_rtde's hard-coded ports (30004, 29999, 30003) and the F/T port 49152 on
one loopback address, so tests and benchmarks that start one there take that address's lock
first (an fcntl lock on a file in the temporary directory, released when the block ends or the
process dies).
"""

import contextlib
import fcntl
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path


def port_lock_file(host: str = "127.0.0.1") -> Path:
    """The lock file of the emulator ports on `host`."""
    suffix = "" if host == "127.0.0.1" else "_" + host.replace(".", "_")
    return Path(tempfile.gettempdir()) / f"ilc_admittance_ur_emulator_ports{suffix}.lock"


@contextlib.contextmanager
def emulator_port_lock(timeout_s: float = 180.0, host: str = "127.0.0.1") -> Iterator[None]:
    """Hold `host`'s lock for the block; TimeoutError if another process holds it `timeout_s`."""
    with open(port_lock_file(host), "w") as handle:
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
