"""Writing a run's files so that a reader, or a run killed half-way, never sees half of one."""

import os
from pathlib import Path


def write_synced(path: Path, data: bytes) -> None:
    """Write `data` to `path` and flush it to disk (a rename after it then publishes it whole)."""
    with path.open("wb") as stream:
        stream.write(data)
        stream.flush()
        os.fsync(stream.fileno())


def replace_atomically(path: Path, data: bytes) -> None:
    """Write `data` to a temporary beside `path`, flushed to disk, then rename it over `path`."""
    temporary = path.with_name(path.name + ".tmp")
    write_synced(temporary, data)
    os.replace(temporary, path)
