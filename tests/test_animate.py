"""`slide animate`: a valid GIF with one frame per state of the trial `slide evaluate` runs, the
robot's colour from its filter's reports, and one-line errors before any work."""

import numpy as np
import pytest
from matplotlib import animation
from PIL import Image

from comparisons.cli import main
from comparisons.evaluate import Trials, run_closed_loop
from comparisons.methods import build
from comparisons.reports.animate import record_trial
from slide.render import SceneArtist, offscreen_figure, rgb_array
from slide.scene import Scene


def test_a_tiny_animation_is_a_gif_with_a_frame_per_state(tmp_path, capsys):
    scene = Scene()
    reference = run_closed_loop(scene, build("nosafety", scene), "influenceable", Trials.sample(scene, 4, 0))
    out = tmp_path / "a.gif"
    argv = ["animate", "--method", "nosafety", "--trials", "4", "--trial", "0", "--seed", "0", "--size", "128x96"]
    assert main(argv + ["--out", str(out)]) == 0
    with Image.open(out) as gif:
        assert gif.format == "GIF" and gif.size == (128, 96)
        assert gif.n_frames == int(reference.end_step[0]) + 1  # the start, then one frame per step to the end
    assert f"{gif.n_frames} frames" in capsys.readouterr().out


def test_the_robot_colour_follows_the_filter_reports():
    """SSA on trial 0 of 4: the frames marked intervened or fallback are as many as the steps the
    evaluator itself counts as interventions for that trial."""
    scene = Scene()
    trials = Trials.sample(scene, 4, 0)
    reference = run_closed_loop(scene, build("ssa", scene), "influenceable", trials)
    frames = record_trial(scene, build("ssa", scene), "influenceable", trials, 0)
    assert len(frames.robot) == len(frames.states) == int(reference.end_step[0]) + 1
    marked = sum(r in ("intervened", "fallback") for r in frames.robot)
    assert marked == int(reference.interventions[0]) > 0
    assert all(b is None for b in frames.beliefs)  # the SSA has no belief
    np.testing.assert_array_equal(frames.states[0], trials.states[0].numpy())


def test_blitted_frames_equal_full_draws():
    """The environment's fast path (static pixels kept, only the arms, goal, belief and title
    redrawn) gives the same pixels as drawing the whole figure."""
    scene, rng = Scene(), np.random.default_rng(0)
    figs = [offscreen_figure(200, 160) for _ in range(2)]
    fast, full = (SceneArtist(f.add_subplot(), scene) for f in figs)
    for _ in range(4):
        x = np.r_[rng.uniform(0, 3, 2), 0, 0, rng.uniform(0, 3, 2), 0, 0]
        args = (x, int(rng.integers(4)), rng.uniform(0, 1, (5, 3)), "intervened", "t")
        fast.update(*args)
        full.update(*args)
        np.testing.assert_array_equal(fast.frame(), rgb_array(figs[1]))


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--method", "bogus"], "unknown method 'bogus'"),
        (["--method", "ssa,nosafety"], "--method takes one method"),
        (["--trial", "5", "--trials", "5"], "--trial must lie in [0, 4]"),
        (["--human", "lazy"], "unknown human 'lazy'"),
    ],
)
def test_bad_options_give_one_line_and_exit_2(tmp_path, capsys, extra, message):
    out = tmp_path / "a.gif"
    assert main(["animate", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and not out.exists()


def test_an_unknown_format_and_mp4_without_ffmpeg_are_refused(tmp_path, capsys):
    assert main(["animate", "--out", str(tmp_path / "a.avi")]) == 2
    assert "give a .gif or .mp4 path" in capsys.readouterr().err
    if animation.writers.is_available("ffmpeg"):
        pytest.skip("ffmpeg is installed: an .mp4 would be written")
    assert main(["animate", "--out", str(tmp_path / "a.mp4")]) == 2
    assert "needs ffmpeg" in capsys.readouterr().err
