"""The one prediction path keeps the predictions of before: three tiny runs stored with what ``evaluate``
and ``experiments.load_run`` predicted with them on 2026-12-23, before the path was made one
(tests/fixtures/predictions/, made by its ``make.py`` at commit 68c8784): plain, test-time views,
an ensemble, a learned variance, both, and sequence smoothing, to 1e-5 relative (a newer jax within
the pinned range may round otherwise)."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

import experiments
from conftest import REPO
from experiments.evaluation import pipeline

FIXTURE = os.path.join(REPO, "tests", "fixtures", "predictions")
RTOL, ATOL = 1e-5, 1e-6
EVALUATIONS = {"plain": (["a"], {}), "tta3": (["a"], {"tta": 3}), "ensemble": (["a", "b"], {}),
               "learned": (["learned"], {}), "smoothing3": (["a"], {"sequence_smoothing": 3}),
               "learned_tta3": (["learned"], {"tta": 3})}  # what make.py ran through python -m experiments.evaluate


@pytest.fixture(scope="module")
def expected():
    with open(os.path.join(FIXTURE, "expected.json")) as f:
        return json.load(f)


def _close(actual, wanted, what):
    np.testing.assert_allclose(np.asarray(actual, np.float64), np.asarray(wanted, np.float64), rtol=RTOL, atol=ATOL,
                               err_msg=what)


@pytest.mark.slow
@pytest.mark.xdist_group("tiny_scene")
@pytest.mark.parametrize("case", list(EVALUATIONS))
def test_evaluate_predicts_what_it_did_before(case, stored_runs, expected, tmp_path):
    members, options = EVALUATIONS[case]
    out = tmp_path / "eval"
    workdirs = [str(stored_runs / m) for m in members]
    pipeline.evaluate(workdirs if len(workdirs) > 1 else workdirs[0], output_dir=str(out), **options)
    wanted = expected["evaluate"][case]
    with open(out / "predictions.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["image_path"] for r in rows] == wanted["image_path"]
    # Since issue 37 an estimator's calibrated bounds are columns too (they did not exist before).
    bounds = {f"{e}_{b}" for e in wanted["uncertainty"] for b in ("position_bound_68_m", "position_bound_95_m",
                                                                  "rotation_bound_68_deg", "rotation_bound_95_deg")}
    assert set(rows[0]) - {"image_path"} == set(wanted["columns"]) | bounds, case
    for column, values in wanted["columns"].items():
        _close([float(r[column]) for r in rows], values, f"{case}: predictions.csv {column}")
    results = json.loads((out / "results.json").read_text())
    for key, value in wanted["standard"].items():
        _close(results["standard"][key], value, f"{case}: {key}")
    assert set(results.get("uncertainty", {})) == set(wanted["uncertainty"])
    for estimator, figures in wanted["uncertainty"].items():
        for key, value in figures.items():
            _close(results["uncertainty"][estimator][key], value, f"{case}: uncertainty {estimator} {key}")


@pytest.mark.slow
@pytest.mark.xdist_group("tiny_scene")
def test_load_run_predicts_what_it_did_before(stored_runs, expected):
    wanted = expected["load_run"]
    images = [os.path.join(FIXTURE, p) for p in wanted["images"]]
    one = experiments.load_run(str(stored_runs / "a"), checkpoint="best", batch_size=4)
    two = experiments.load_run([str(stored_runs / "a"), str(stored_runs / "b")], checkpoint="best", batch_size=4)
    learned = experiments.load_run(str(stored_runs / "learned"), checkpoint="best", batch_size=4)
    results = {"plain": one.localize(images), "tta3": one.localize(images, tta=3, uncertainty=True),
               "smoothing3": one.localize(images, sequence_smoothing=3),
               "ensemble": two.localize(images, uncertainty=True),
               "ensemble_tta2": two.localize(images, tta=2, uncertainty=True),
               "learned": learned.localize(images, uncertainty=True)}
    _close(one.motors(images), wanted["motors"], "motors")
    for case, result in results.items():
        _close(result[0], wanted[case]["position"], f"{case}: position")
        _close(result[1], wanted[case]["quaternion"], f"{case}: quaternion")
        if "sigmas" in wanted[case]:
            assert set(result[2]) == set(wanted[case]["sigmas"])
            for key, value in wanted[case]["sigmas"].items():
                _close(result[2][key], value, f"{case}: {key}")
