"""Suite-wide collection rules: the tests that run the UR emulator form two xdist groups.

Each pytest-xdist worker runs its emulators on a loopback address of its own
(tests/emulator_harness.py, `emulator_host`), one at a time under that address's port lock, so
the two groups run side by side on two workers (`pytest -n N --dist loadgroup`, as `make test`
runs the suite), first, while the other workers take the rest; without xdist nothing changes."""

from pathlib import Path

import pytest

#: The test files whose tests start the emulator, by group: the station rig over ur_rtde, and
#: the interface, the faults and the emulator itself (about the same time each).
EMULATOR_GROUPS = {
    "test_hardware_rig.py": "ur_emulator_rig",
    "test_hardware_faults.py": "ur_emulator_io",
    "test_hardware_interface.py": "ur_emulator_io",
    "test_ur_emulator.py": "ur_emulator_io",
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    def group(item: pytest.Item) -> str | None:
        return EMULATOR_GROUPS.get(Path(str(item.fspath)).name)

    for item in items:
        if name := group(item):
            item.add_marker(pytest.mark.xdist_group(name))
    # The longest groups first, so that neither starts last on an otherwise idle machine.
    items.sort(key=lambda item: group(item) is None)
