"""Animations of a run (safehull.views.animate): what the frames show, and the files."""

from __future__ import annotations

import numpy as np
import pytest

import safehull
from safehull.cli.main import main
from safehull.views.animate import _Scene, animate, auto_plane, frame_samples


@pytest.fixture(scope="module")
def run():
    return safehull.simulate(safehull.load_scenario("paper-ecbf", {"time.horizon_s": 8.0}))


def test_frames_show_the_flight_at_the_chosen_speed():
    t = np.arange(0, 10.001, 0.01)
    s = frame_samples(t, speed=4.0, fps=20.0)  # 0.2 s of flight a frame
    assert len(s) == 51 and s[0] == 0 and s[-1] == len(t) - 1
    np.testing.assert_allclose(t[s], np.arange(51) * 0.2, atol=1e-9)


def test_a_frame_draws_the_followers_and_highlights_the_closest_pair(run):
    """In the x-y view the follower markers sit at the run's positions of that sample,
    each with its downwash ellipse of diameter D_s, and the red segment joins the pair
    the log names closest."""
    scene = _Scene(run, "xy")
    s = 400
    image = scene.draw(s)
    assert image.shape == (720, 960, 3) and image.std() > 10
    np.testing.assert_allclose(scene.followers.get_offsets(), np.asarray(run["x"])[s, :, :2])
    np.testing.assert_allclose(scene.ellipses.get_offsets(), np.asarray(run["x"])[s, :, :2])
    margin, nearest = np.asarray(run["pair_margin"])[s], np.asarray(run["nearest_follower"])[s]
    i = int(np.argmin(margin))
    ends = np.asarray(run["x"])[s, [i, nearest[i] - 1], :2]
    np.testing.assert_allclose(np.column_stack(scene.pair.get_data()), ends)
    assert auto_plane(run) == "xy"


def test_animate_writes_mp4_and_gif_and_the_cli_says_where(run, tmp_path, capsys):
    path, frames = animate(run, tmp_path / "f.mp4", speed=8.0, fps=10.0)
    assert path.suffix == ".mp4" and frames == 11
    head = path.read_bytes()[:12]
    assert head[4:8] == b"ftyp"  # an MP4 container
    gif, frames = animate(run, tmp_path / "f.gif", speed=8.0, fps=10.0, plane="xz")
    from PIL import Image

    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames == frames == 11
    with pytest.raises(ValueError, match="mp4 or .gif"):
        animate(run, tmp_path / "f.avi")
    folder = tmp_path / "run"
    run.save(folder)
    assert main(["animate", str(folder), "--speed", "16", "--fps", "5", "--plane", "3d"]) == 0
    assert (folder / "flight.mp4").exists() and "flight.mp4" in capsys.readouterr().out
    assert main(["animate", str(tmp_path / "nothing")]) == 2
