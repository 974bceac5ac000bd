"""Suite-wide collection rules: the tests that run the UR emulator form one xdist group.

The emulator's ports are fixed (tests/emulator_harness.py holds a lock across processes), so
those tests run one after another on one worker (`pytest -n N --dist loadgroup`, as `make test`
runs the suite), first, while the other workers take the rest; without xdist nothing changes."""

from pathlib import Path

import pytest

#: The test files whose tests start the emulator (and so hold its ports).
EMULATOR_FILES = {
    "test_hardware_faults.py",
    "test_hardware_interface.py",
    "test_hardware_rig.py",
    "test_ur_emulator.py",
}
EMULATOR_GROUP = "ur_emulator"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    def uses_emulator(item: pytest.Item) -> bool:
        return Path(str(item.fspath)).name in EMULATOR_FILES

    for item in items:
        if uses_emulator(item):
            item.add_marker(pytest.mark.xdist_group(EMULATOR_GROUP))
    # The longest group first, so that it does not start last on an otherwise idle machine.
    items.sort(key=lambda item: not uses_emulator(item))
