"""report.learning_curve: the learning-curve section and figure from a fixture results table."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from rcvbench import columns
from rcvbench.report import learning_curve
from rcvbench.report.plotting import save_figure


def _results(noise: float = 0.0) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = []
    for level, a in (("easy", -4.0), ("lmo", -7.0)):
        for frames in (300, 1200):
            for steps in (250, 1000, 4000):
                for obj in (1, 2):
                    vcs = 1 / (1 + math.exp(-(a + 0.8 * math.log(steps) + (frames == 1200))))
                    rows.append(
                        {
                            "synth.level": level,
                            "train.reg_steps": steps,
                            "train.reg_frames": frames,
                            "obj_id": obj,
                            "train_vcs": 100 * vcs + rng.normal(0, noise),
                            "train_radius_err_mm": 20 / (1 + vcs),
                            "train_vcs_const": 7.0,
                            "train_vcs_frame_mean": 9.0,
                            "vcs": 80 * vcs,
                            "kp_err_mm": 100 * (1 - vcs),
                            columns.score(columns.ACC_ADD_OR_ADDS): 90 * vcs,
                        }
                    )
    return pd.DataFrame(rows)


def test_the_section_has_a_table_per_level_and_the_steps_each_target_needs():
    md = learning_curve.curve_markdown(_results(noise=1.0))
    assert "### easy" in md and "### lmo" in md
    assert md.index("### easy") < md.index("### lmo")
    assert "| 1,200 | val VCS % |" in md and "| 300 | ADD(S) % |" in md
    assert "No-shape baselines (val VCS): constant 7.0 %, frame mean 9.0 %." in md
    # easy's trend at 1,200 frames: logit = -3 + 0.8 log s -> VCS 0.5 at e^(3/0.8) ~ 43 steps
    easy = md[md.index("### easy") : md.index("### lmo")]
    reach = float(easy.split("VCS 0.5 at ")[1].split(" steps")[0].replace(",", ""))
    assert 25 < reach < 70
    assert "(95 %:" in easy and "paper's ED_M: VCS 0.94" in easy


def test_a_table_that_does_not_vary_steps_is_no_learning_curve():
    df = _results()
    assert learning_curve.is_learning_curve(df)
    assert not learning_curve.is_learning_curve(df[df["train.reg_steps"] == 250])


def test_the_figure_is_written(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    paths = learning_curve.fig_learning_curve(_results(), tmp_path, save_figure)
    assert {p.name for p in paths} == {"learning_curve.png", "learning_curve.pdf"}
    assert all(p.stat().st_size > 1000 for p in paths)


def test_cells_sharing_one_ed_m_are_one_point_of_the_trend():
    df = _results(noise=1.0)
    one = df[(df["synth.level"] == "easy") & (df["train.reg_frames"] == 1200)]
    twice = pd.concat([one.assign(**{"eval.seg_threshold": t}) for t in (0.5, 0.8)])
    trend, reach = learning_curve.trend_of(one)
    again, reach_again = learning_curve.trend_of(twice)
    assert again.n == trend.n == 6  # 3 budgets x 2 objects, not 12
    assert (reach_again[0].low, reach_again[0].high) == (reach[0].low, reach[0].high)
