"""Degenerate cases in figures say what they are (issue 41, item 1): an axes with no data says so,
step ticks of a small budget are not "0.24k", and a constant multiplier gets no offset label."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

from fleetbench.analysis.figures import _curves, _steps_formatter  # noqa: E402


def test_an_axes_nobody_logged_anything_on_says_no_data():
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    assert _curves(ax, {"mappo": []}, "train_depletion_rate", ["mappo"], kind="update") == 0
    assert any(t.get_text().startswith("no data: no run logged 'train_depletion_rate'") for t in ax.texts)
    plt.close(fig)


def test_step_ticks_read_as_steps_at_every_budget():
    f = _steps_formatter()
    assert [f(v, None) for v in (0, 60, 240, 9_600, 10_000, 256_000)] == ["0", "60", "240", "9600", "10k", "256k"]


def test_a_progress_line_that_ends_early_says_done_not_an_eta():
    import io

    from fleetbench.common.progress import Progress

    out = io.StringIO()
    bar = Progress("render", 100, unit="RL step", stream=out, every_s=1e9)
    bar.update(17)
    bar.close(finished=True)
    line = out.getvalue().strip().splitlines()[-1]
    assert "17/17 RL steps (100%)" in line and "ETA 0m00s" in line


def test_render_gif_frames_are_enlarged_and_labelled():
    import numpy as np

    from fleetbench.bench.policy_io import label_frames
    from fleetbench.scenarios.render import rgb_frame

    poses = np.array([[0.0, 0.0, 0.0], [0.5, 0.2, 1.0]])
    f = rgb_frame(poses, np.array([[1.0, 0.5], [-1.0, -0.5]]), np.array([0.9, 0.3]), np.array([False, False]),
                  (-1.6, 1.6, -1.0, 1.0), 0.15, 0.2)
    out = label_frames([f, f], "mappo on navigation-n2", 100, 2)
    h, w = f.shape[:2]
    assert len(out) == 2 and out[0].shape == (2 * h + 44, 2 * w, 3)
    assert (out[0][:30] < 128).any() and not np.array_equal(out[0][:15], out[1][:15])  # the step counter moves
    assert (out[0][30 + 2 * h:] < 128).any()  # robot indices under the battery bars
