"""The demo's bar: both standard median ratios over the mean-pose baseline must reach their minimum."""

from __future__ import annotations

from experiments import demo


def test_demo_bar_needs_both_ratios():
    results = {"standard": {"median_position_m": 2.0, "median_rotation_deg": 10.0},
               "mean_pose_baseline": {"median_position_m": 10.0, "median_rotation_deg": 30.0}}
    assert demo.bar(results, 5.0, 3.0) == (True, 5.0, 3.0)
    assert demo.bar(results, 5.1, 3.0)[0] is False
    assert demo.bar(results, 5.0, 3.1)[0] is False
