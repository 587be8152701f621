"""The coverage report of docs/uncertainty.md (``experiments.studies.uncertainty.coverage``) on synthetic
evaluations whose errors have a known distribution: the calibrated bounds' coverage is read from the
columns, and leaving one walk out tells an unbiased calibration from one walk that is harder than the rest, and the paired
comparison tells a sigma that ranks the errors from a shuffled one (and finds nothing between equals)."""

from __future__ import annotations

import csv
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from experiments.inference import calibration
from experiments.studies.uncertainty import coverage

LEVELS = calibration.LEVELS
ROOT = pathlib.Path(__file__).resolve().parents[2]


def _write(folder, rows: list[dict]) -> str:
    """``rows`` as ``folder/predictions.csv``; returns the folder."""
    with open(folder / "predictions.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return str(folder)


def _evaluation(tmp_path, walks: int = 6, frames: int = 120, harder: dict | None = None, seed: int = 0):
    """An evaluation folder whose ``predictions.csv`` has the ``tta`` estimator: sigmas log-uniform, errors
    ``sigma * |N(0, 1)|`` (times ``harder[walk]`` on those walks), bounds from a calibration on a fresh draw."""
    rng = np.random.default_rng(seed)
    rows = []
    fresh_sigma = np.exp(rng.uniform(-1, 1, 4000))
    fresh = {"position_sigma_m": fresh_sigma, "rotation_sigma_deg": fresh_sigma,
             "position_error_m": fresh_sigma * np.abs(rng.normal(size=4000)),
             "rotation_error_deg": fresh_sigma * np.abs(rng.normal(size=4000))}
    fitted = calibration.fit(fresh, fresh, LEVELS, estimator="tta", fitted_on="a fresh draw")
    for w in range(walks):
        factor = (harder or {}).get(w, 1.0)
        sigma = np.exp(rng.uniform(-1, 1, frames))
        error_p, error_r = (factor * sigma * np.abs(rng.normal(size=frames)) for _ in range(2))
        bound = calibration.bounds(fitted, {"position_sigma_m": sigma, "rotation_sigma_deg": sigma})
        for i in range(frames):
            row = {"image_path": f"walk_{w:02d}/frame{i:05d}.jpg", "position_error_m": error_p[i],
                   "rotation_error_deg": error_r[i], "tta_position_sigma_m": sigma[i],
                   "tta_rotation_sigma_deg": sigma[i]}
            row.update({f"tta_{k}": v[i] for k, v in bound.items()})
            rows.append(row)
    return _write(tmp_path, rows)


def test_the_report_reads_the_calibrated_coverage_and_the_raw_one(tmp_path):
    columns = coverage.read_columns(_evaluation(tmp_path))
    assert coverage.estimators(columns) == ["tta"]
    rows = coverage.estimator_rows(columns, "tta", block=9, samples=200)
    for metric, row in rows.items():
        assert row["frames"] == 720
        assert abs(row["calibrated_68"] - 0.68) < 0.05 and abs(row["calibrated_95"] - 0.95) < 0.03
        # a half-normal error: sigma holds 68 %, 2 sigma 95 % (the raw reading is right for these sigmas)
        assert row["naive_68"] == pytest.approx(stats.chi.cdf(1.0, 1), abs=0.05)
        lo, hi = row["calibrated_68_ci"]
        assert lo < row["calibrated_68"] < hi
        assert row["spearman"] > 0.3
        per_walk = row["calibrated_68_per_walk"]
        assert sorted(per_walk) == [f"walk_{w:02d}" for w in range(6)]
        assert np.mean(list(per_walk.values())) == pytest.approx(row["calibrated_68"])  # equal walks
    assert "range of walks" in coverage.markdown({"synthetic": {"tta": rows}})


def test_leaving_one_walk_out_is_nominal_on_exchangeable_walks(tmp_path):
    found = coverage.leave_one_walk_out(coverage.read_columns(_evaluation(tmp_path, frames=200)), "tta")
    assert set(found) == {"coverage_position_68", "coverage_position_95", "coverage_rotation_68",
                          "coverage_rotation_95"}
    for key, entry in found.items():
        level = int(key[-2:]) / 100
        assert len(entry["per_walk"]) == 6 and set(entry["frames"].values()) == {200}
        assert abs(entry["mean"] - level) < 0.03
        assert entry["expected_sd_of_3_walks"] == pytest.approx(entry["sd"] / np.sqrt(3))


def test_leaving_one_walk_out_finds_the_walk_that_is_harder_than_the_rest(tmp_path):
    found = coverage.leave_one_walk_out(coverage.read_columns(_evaluation(tmp_path, harder={2: 2.0})), "tta")
    shares = found["coverage_position_68"]["per_walk"]
    assert min(shares, key=shares.get) == "walk_02" and shares["walk_02"] < 0.45
    assert all(v > 0.6 for w, v in shares.items() if w != "walk_02")
    assert found["coverage_position_68"]["sd"] > 0.1


def test_leaving_one_walk_out_needs_three_walks(tmp_path):
    with pytest.raises(ValueError, match=r"tta has frames of 2 walk\(s\), expected at least 3"):
        coverage.leave_one_walk_out(coverage.read_columns(_evaluation(tmp_path, walks=2)), "tta")


def _shuffled_sigmas(source: str, out_dir, seed: int = 1) -> str:
    """A copy of the evaluation ``source`` whose ``tta`` sigmas and bounds are permuted over the frames: the
    same frames and errors, a sigma that says nothing about them."""
    with open(f"{source}/predictions.csv") as f:
        rows = list(csv.DictReader(f))
    order = np.random.default_rng(seed).permutation(len(rows))
    keys = [k for k in rows[0] if k.startswith("tta_")]
    shuffled = [{**row, **{k: rows[j][k] for k in keys}} for row, j in zip(rows, order)]
    out_dir.mkdir()
    return _write(out_dir, shuffled)


def test_compare_finds_the_sigma_that_ranks_the_errors_and_nothing_between_equals(tmp_path):
    (tmp_path / "a").mkdir()
    informative = _evaluation(tmp_path / "a")
    uninformative = _shuffled_sigmas(informative, tmp_path / "b")
    found = coverage.compare_table([("ranked vs shuffled", informative, uninformative, 9),
                                    ("itself", informative, informative, 9)], samples=1000)
    for metric in ("position", "rotation"):
        diff = found["ranked vs shuffled"]["tta"][f"{metric}_spearman"]
        assert diff["difference"] > 0.3 and diff["ci95"][0] > 0 and diff["holm_significant"]
        same_errors = found["ranked vs shuffled"]["tta"][f"{metric}_median_error"]
        assert same_errors["difference"] == 0.0 and not same_errors["holm_significant"]
        for entry in found["itself"]["tta"].values():
            assert entry["difference"] == 0.0 and entry["ci95"] == [0.0, 0.0] and entry["holm_adjusted_p"] == 1.0
    assert len(found["itself"]["tta"]) == 8  # median error, Spearman, 68 % and 95 % coverage, per metric
    assert "| ranked vs shuffled | tta | position_spearman |" in coverage.compare_markdown(found)


def test_compare_refuses_evaluations_of_other_frames(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = coverage.read_columns(_evaluation(tmp_path / "a", walks=6))
    b = coverage.read_columns(_evaluation(tmp_path / "b", walks=5))
    with pytest.raises(ValueError, match=r"compare tta: the two evaluations are not of the same frames in the same "
                                         r"order \(720 and 600 frames\)"):
        coverage.compare(a, b, "tta", block=9)


def test_the_command_writes_the_comparison_and_refuses_a_malformed_one(tmp_path):
    (tmp_path / "a").mkdir()
    informative = _evaluation(tmp_path / "a")
    uninformative = _shuffled_sigmas(informative, tmp_path / "b")
    out = tmp_path / "report.json"
    command = [sys.executable, "-m", "experiments.uncertainty_coverage", f"--eval=a={informative}:9",
               f"--out={out}", "--samples=200"]
    done = subprocess.run(command + [f"--compare=pair={informative},{uninformative}:9"], capture_output=True,
                          text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    report = json.loads(out.read_text())
    assert set(report) == {"a", "compare"} and set(report["compare"]["pair"]["tta"]) >= {"position_spearman"}
    assert "| pair | tta | position_spearman |" in done.stdout
    bad = subprocess.run(command + [f"--compare=pair={informative}:9"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode != 0 and "expected LABEL=DIR_A,DIR_B:BLOCK" in bad.stderr
