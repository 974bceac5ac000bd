"""A Meshcat replay (StaticHtml) of a short station episode renders in a real browser.

Headless Chromium screenshots the replay and an empty Meshcat scene's StaticHtml; the station's
robot and switch box must change a substantial part of the picture. Skipped only when
/usr/bin/chromium is missing (CI installs it, .ci/run).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread
from pydrake.systems.analysis import Simulator

from station.episode_recording import frame_station, quiet_meshcat, save_recording
from station.scenario import load_scenario
from station.station_rig import build_scripted_rig, stroke_samples, task_stroke

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = pytest.mark.skipif(not CHROMIUM.is_file(), reason="needs /usr/bin/chromium")
#: Pixels that must differ from the empty scene's (of 800 x 600): the framed station changes
#: about 17 000 of them (measured).
MIN_CHANGED_PIXELS = 5000


def screenshot(html: Path, png: Path, profile: Path) -> np.ndarray:
    command = [
        str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
        "--no-first-run", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", f"--user-data-dir={profile}", "--enable-unsafe-swiftshader",
        "--window-size=800,600", "--virtual-time-budget=5000", f"--screenshot={png}",
        f"file://{html}",
    ]  # fmt: skip
    try:
        subprocess.run(command, capture_output=True, timeout=60, check=True)
    except subprocess.TimeoutExpired:
        # Headless Chromium now and then never finishes a --virtual-time-budget run (seen once
        # in a clean-clone CI run; the same page takes ~3 s otherwise): once more, new profile.
        command[command.index(f"--user-data-dir={profile}")] = f"--user-data-dir={profile}_retry"
        subprocess.run(command, capture_output=True, timeout=60, check=True)
    assert png.is_file(), f"chromium wrote no screenshot of {html}"
    return imread(str(png))[:, :, :3]


def test_station_replay_renders_in_chromium(tmp_path: Path) -> None:
    empty = quiet_meshcat()
    frame_station(empty)
    (tmp_path / "empty.html").write_text(empty.StaticHtml())

    # A short episode: the first 0.4 s of the button press, played open loop on the station.
    meshcat = quiet_meshcat()
    frame_station(meshcat)
    scenario = load_scenario("press_auto_reset")
    samples = stroke_samples(task_stroke(scenario), scenario.control_period_s)[:51]
    rig = build_scripted_rig(scenario, samples, meshcat)
    simulator = Simulator(rig.diagram)
    rig.start_episode(simulator.get_mutable_context())
    meshcat.StartRecording(set_visualizations_while_recording=False)
    simulator.Initialize()
    simulator.AdvanceTo(float(samples[-1, 0]))
    replay = tmp_path / "replay.html"
    save_recording(meshcat, [replay])
    meshcat.DeleteRecording()
    assert "animation" in replay.read_text().lower()

    blank = screenshot(tmp_path / "empty.html", tmp_path / "empty.png", tmp_path / "profile_0")
    shown = screenshot(replay, tmp_path / "replay.png", tmp_path / "profile_1")
    assert shown.shape == blank.shape == (600, 800, 3)
    assert blank.std() > 0.01  # the empty scene itself rendered (background and grid)
    changed = int(np.count_nonzero(np.abs(shown - blank).max(axis=2) > 0.08))
    assert changed > MIN_CHANGED_PIXELS, f"only {changed} pixels differ from an empty scene"
