"""A study: a grid of run configs x seeds trained one after another, then collected into one table.

``run_study(study, workdir)`` trains every entry of ``study.runs`` (``configs/studies/losses.py`` says what
an entry holds) for each of its seeds in ``workdir/<name>/seed_<k>`` with
:func:`experiments.train_lib.train_and_evaluate` and evaluates it on the test split
(:func:`experiments.evaluation.evaluate`). It is resumable: a run whose ``study_run.json`` exists is
finished and skipped; a run killed while training resumes from its own checkpoints (the trainer's exact
resume). ``collect(study, workdir)`` reads every ``results.json`` into ``workdir/study.json``,
``workdir/study.md`` (the tables) and ``workdir/study_<scene>.png`` (per method: medians, mean and spread
over seeds) and ``workdir/study_cdf_<scene>.png`` (error CDFs of each method's median seed).

Significance (:func:`compare`): for each method X and the reference (``study.reference``, motor MSE), the
per-seed differences ``d_k = median_X(seed k) - median_ref(seed k)`` (seeds pair the data order and the
initialisation); a difference is called only when every ``d_k`` has the same sign and ``|mean d|`` exceeds
the larger of the two methods' seed standard deviations; otherwise it is "within the seed spread".
"""

from __future__ import annotations

import csv
import json
import os
import time

import ml_collections
import numpy as np
from absl import logging

from experiments import reporting

DONE_FILE = "study_run.json"
METRICS = (("standard", "median_position_m"), ("standard", "median_rotation_deg"),
           ("paper", "median_position_m"), ("paper", "median_rotation_deg"))


def order(study) -> list[str]:
    """The entries in ``study.order`` (every entry once), checked so that each entry's ``init_from`` and
    ``select_from`` come before it."""
    names = list(study.order)
    if sorted(names) != sorted(study.runs):
        raise ValueError(f"study.order {names} must list every entry of study.runs {sorted(study.runs)} once")
    for i, name in enumerate(names):
        entry = study.runs[name]
        for needed in ([entry.init_from] if entry.init_from else []) + list(entry.select_from):
            if needed not in names[:i]:
                raise ValueError(f"study entry {name!r} needs {needed!r} to run before it (study.order)")
    return names


def run_dir(workdir: str, name: str, seed: int) -> str:
    return os.path.join(workdir, name, f"seed_{seed}")


def _read_json(path: str) -> dict:
    with open(path) as f:
        return json.load(f)


def scene_lam(study, scene: str, config, workdir: str) -> float:
    """The lam ``experiments.lambda_analysis`` recommends for ``scene``'s training poses (cached in
    ``workdir/lambda/<scene>``); the config's own lam when the analysis recommends none."""
    from experiments import lambda_analysis

    out = os.path.join(workdir, "lambda", scene)
    path = os.path.join(out, "lambda_analysis.json")
    result = _read_json(path) if os.path.exists(path) else lambda_analysis.run(config, out)
    lam = result["recommendation"]["lam"]
    if lam is None:
        logging.warning("lambda_analysis recommends no lam for %s: using the config's %g", scene, config.lam)
        return float(config.lam)
    return float(lam)


def resolved_config(study, name: str, seed: int, workdir: str, lams: dict) -> ml_collections.ConfigDict:
    """Entry ``name``'s run config for ``seed``: its lam (``lam_factor`` x the scene's), the seed, the
    run it starts from and the selected value of its ``select_field``."""
    entry = study.runs[name]
    config = ml_collections.ConfigDict(entry.config.to_dict())
    if entry.scene not in lams:
        lams[entry.scene] = scene_lam(study, entry.scene, config, workdir)
    config.lam = lams[entry.scene] * float(entry.lam_factor)
    config.seed = int(seed)
    if entry.init_from:
        config.init_from_workdir = run_dir(workdir, entry.init_from, seed)
    if entry.select_from:
        choice = select(study, name, workdir)
        config[entry.select_field] = choice["value"]
    return config


def select(study, name: str, workdir: str) -> dict:
    """The candidate of entry ``name`` with the lowest validation score ``median_pos / baseline_pos +
    median_rot / baseline_rot`` (standard medians on the validation split of each candidate's first seed,
    divided by the mean-pose baseline's on the same split): ``{"candidate", "value", "scores"}``."""
    entry = study.runs[name]
    scores = {}
    for candidate in entry.select_from:
        seed = study.runs[candidate].seeds[0]
        path = os.path.join(run_dir(workdir, candidate, seed), "eval_validation", "results.json")
        if not os.path.exists(path):
            raise ValueError(f"study entry {name!r} selects from {candidate!r}, whose validation results {path} "
                             "do not exist yet: list the candidates before it")
        r = _read_json(path)
        s, b = r["standard"], r["mean_pose_baseline"]
        scores[candidate] = (s["median_position_m"] / b["median_position_m"]
                             + s["median_rotation_deg"] / b["median_rotation_deg"])
    best = min(scores, key=scores.get)
    value = study.runs[best].config[entry.select_field]
    return {"candidate": best, "value": value, "scores": scores, "field": entry.select_field}


def is_selection_candidate(study, name: str) -> bool:
    return any(name in e.select_from for e in study.runs.values())


def run_one(study, name: str, seed: int, workdir: str, lams: dict) -> dict:
    """Trains (or resumes) and evaluates one run unless it is finished; returns its ``study_run.json``."""
    from experiments import evaluation, train_lib

    directory = run_dir(workdir, name, seed)
    done = os.path.join(directory, DONE_FILE)
    if os.path.exists(done):
        logging.info("study: %s seed %d finished earlier (%s): skipped", name, seed, done)
        return _read_json(done)
    entry = study.runs[name]
    config = resolved_config(study, name, seed, workdir, lams)
    t0 = time.perf_counter()
    logging.info("study: training %s seed %d in %s", name, seed, directory)
    train_lib.train_and_evaluate(config, directory)
    trained = time.perf_counter() - t0
    evaluation.evaluate(directory, split="test", retrieval=tuple(entry.retrieval))
    if is_selection_candidate(study, name):
        evaluation.evaluate(directory, split="validation")
    record = {"name": name, "seed": seed, "method": entry.method, "scene": entry.scene, "lam": float(config.lam),
              "train_seconds": trained, "total_seconds": time.perf_counter() - t0}
    if entry.select_from:
        record["selection"] = select(study, name, workdir)
    with open(done, "w") as f:
        json.dump(record, f, indent=2)
    release_memory()
    return record


def release_memory() -> None:
    """Drops the finished run's compiled programs and buffers: one process makes every run, and without
    this XLA's caches grow until the OS refuses memory (after about 20 runs of the loss study)."""
    import gc

    import jax

    jax.clear_caches()
    gc.collect()


def run_study(study, workdir: str) -> dict:
    """Runs every entry x seed in order (skipping finished runs), then :func:`collect`; returns its dict."""
    workdir = os.path.abspath(workdir)
    os.makedirs(workdir, exist_ok=True)
    lams: dict[str, float] = {}
    t0 = time.perf_counter()
    for name in order(study):
        for seed in study.runs[name].seeds:
            run_one(study, name, int(seed), workdir, lams)
    logging.info("study: all runs finished in %.0f s (this invocation)", time.perf_counter() - t0)
    return collect(study, workdir)


def _summary(values: list[float]) -> dict:
    return {"mean": float(np.mean(values)), "std": float(np.std(values, ddof=1)) if len(values) > 1 else 0.0,
            "values": [float(v) for v in values]}


def _rows_of(study, workdir: str) -> list[dict]:
    """One row per (scene, method): per-seed medians of the trained runs, retrieval and the references."""
    rows = []
    for name in order(study):
        entry = study.runs[name]
        results = []
        for seed in entry.seeds:
            path = os.path.join(run_dir(workdir, name, seed), "results.json")
            if os.path.exists(path):
                results.append((int(seed), _read_json(path)))
        if not results:
            continue
        rows.append(_row(entry.scene, entry.method, name, [(s, r) for s, r in results], lambda r: r))
        for k in entry.retrieval:
            rows.append(_row(entry.scene, f"retrieval, k={k} ({entry.method} features)", name, results,
                             lambda r, k=k: r["retrieval"][f"k{k}"]))
        if entry.retrieval:
            rows.append(_row(entry.scene, "nearest training pose (oracle)", name, results[:1],
                             lambda r: r["nearest_training_pose_oracle"]))
        if entry.method == study.reference:
            rows.append(_row(entry.scene, "mean pose", name, results[:1],
                             lambda r: {"standard": r["mean_pose_baseline"], "paper": None}))
    return rows


def _row(scene, method, name, results, part) -> dict:
    row = {"scene": scene, "method": method, "entry": name, "seeds": [s for s, _ in results]}
    for kind, key in METRICS:
        values = [part(r)[kind][key] for _, r in results if part(r).get(kind)]
        row[f"{kind}.{key}"] = _summary(values) if values else None
    return row


def compare(rows: list[dict], reference: str) -> list[dict]:
    """Per scene, each method against ``reference`` on the standard medians (see the module docstring)."""
    out = []
    for ref in [r for r in rows if r["method"] == reference]:
        for row in rows:
            if row["scene"] != ref["scene"] or row is ref or len(row["seeds"]) < 2:
                continue
            for key in ("standard.median_position_m", "standard.median_rotation_deg"):
                mine = dict(zip(row["seeds"], row[key]["values"]))
                theirs = dict(zip(ref["seeds"], ref[key]["values"]))
                common = sorted(set(mine) & set(theirs))
                d = [mine[s] - theirs[s] for s in common]
                spread = max(row[key]["std"], ref[key]["std"])
                called = len(d) >= 2 and (all(x > 0 for x in d) or all(x < 0 for x in d)) and abs(np.mean(d)) > spread
                verdict = ("within the seed spread" if not called else
                           f"{reference} {'better' if np.mean(d) > 0 else 'worse'}")
                out.append({"scene": ref["scene"], "method": row["method"], "metric": key, "seeds": common,
                            "differences": d, "mean_difference": float(np.mean(d)) if d else None,
                            "seed_spread": spread, "verdict": verdict})
    return out


def _cell(summary, digits=2) -> str:
    if summary is None:
        return "-"
    if len(summary["values"]) == 1:
        return f"{summary['mean']:.{digits}f}"
    return f"{summary['mean']:.{digits}f} ± {summary['std']:.{digits}f}"


def markdown(rows: list[dict], comparisons: list[dict], reference: str) -> str:
    """The study's tables: medians (mean ± std over seeds; one value for single-seed rows), then the
    comparison with ``reference``."""
    lines = []
    for scene in dict.fromkeys(r["scene"] for r in rows):
        lines += [f"### {scene}", "",
                  "| method | seeds | median position (m) | median rotation (°) | paper-compatible position (m) | "
                  "paper-compatible rotation (°) |", "|---|---|---|---|---|---|"]
        for r in [r for r in rows if r["scene"] == scene]:
            lines.append(f"| {r['method']} | {len(r['seeds'])} | {_cell(r['standard.median_position_m'])} | "
                         f"{_cell(r['standard.median_rotation_deg'])} | {_cell(r['paper.median_position_m'])} | "
                         f"{_cell(r['paper.median_rotation_deg'])} |")
        lines += ["", f"Against {reference} (per-seed differences of the standard medians, X - {reference}):", "",
                  "| method | metric | differences | mean | seed spread | verdict |", "|---|---|---|---|---|---|"]
        for c in [c for c in comparisons if c["scene"] == scene and c["differences"]]:
            metric = "position (m)" if "position" in c["metric"] else "rotation (°)"
            diffs = ", ".join(f"{x:+.2f}" for x in c["differences"])
            lines.append(f"| {c['method']} | {metric} | {diffs} | {c['mean_difference']:+.2f} | "
                         f"{c['seed_spread']:.2f} | {c['verdict']} |")
        lines.append("")
    return "\n".join(lines)


def _errors(directory: str) -> tuple[np.ndarray, np.ndarray]:
    with open(os.path.join(directory, reporting.PREDICTIONS_FILE)) as f:
        rows = list(csv.DictReader(f))
    return (np.array([float(r["position_error_m"]) for r in rows]),
            np.array([float(r["rotation_error_deg"]) for r in rows]))


def plot(rows: list[dict], study, workdir: str) -> list[str]:
    """Per scene: medians per method (mean, error bar = std over seeds) and the error CDFs of each trained
    method's median seed. Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for scene in dict.fromkeys(r["scene"] for r in rows):
        mine = [r for r in rows if r["scene"] == scene and r["standard.median_position_m"]]
        fig, axes = plt.subplots(1, 2, figsize=(12, 0.45 * len(mine) + 1.5))
        for ax, key, unit in zip(axes, ("standard.median_position_m", "standard.median_rotation_deg"), ("m", "°")):
            means = [r[key]["mean"] for r in mine]
            stds = [r[key]["std"] for r in mine]
            ax.barh(range(len(mine)), means, xerr=stds, color="tab:blue", alpha=0.8)
            ax.set_yticks(range(len(mine)), [r["method"] for r in mine], fontsize=8)
            ax.invert_yaxis()
            ax.set_xlabel(f"median error ({unit}), mean ± std over seeds")
        axes[0].set_title(f"{scene}: position")
        axes[1].set_title(f"{scene}: rotation")
        fig.tight_layout()
        path = os.path.join(workdir, f"study_{scene}.png")
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
        for r in [r for r in mine if r["method"] == study.runs[r["entry"]].method and len(r["seeds"]) > 1]:
            values = r["standard.median_position_m"]["values"]
            seed = r["seeds"][int(np.argsort(values)[len(values) // 2])]
            directory = run_dir(workdir, r["entry"], seed)
            if not os.path.exists(os.path.join(directory, reporting.PREDICTIONS_FILE)):
                logging.warning("study: no per-frame predictions in %s: %s left out of the CDF plot", directory,
                                r["method"])
                continue
            pos, rot = _errors(directory)
            for ax, err in zip(axes, (pos, rot)):
                ax.plot(np.sort(err), np.arange(1, len(err) + 1) / len(err), label=f"{r['method']} (seed {seed})")
        for ax, unit in zip(axes, ("position error (m)", "rotation error (°)")):
            ax.set_xscale("log")
            ax.set_xlabel(unit)
            ax.set_ylabel("fraction of test frames")
            ax.grid(alpha=0.3)
        axes[1].legend(fontsize=7)
        fig.suptitle(f"{scene}: error CDFs of each method's median seed")
        fig.tight_layout()
        path = os.path.join(workdir, f"study_cdf_{scene}.png")
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written


def collect(study, workdir: str) -> dict:
    """Reads every finished run into ``study.json``, ``study.md`` and the plots; returns the study dict."""
    workdir = os.path.abspath(workdir)
    rows = _rows_of(study, workdir)
    comparisons = compare(rows, study.reference)
    records = []
    for name in order(study):
        for seed in study.runs[name].seeds:
            done = os.path.join(run_dir(workdir, name, seed), DONE_FILE)
            if os.path.exists(done):
                records.append(_read_json(done))
    out = {"reference": study.reference, "rows": rows, "comparisons": comparisons, "runs": records,
           "wall_seconds_of_runs": sum(r["total_seconds"] for r in records)}
    with open(os.path.join(workdir, "study.json"), "w") as f:
        json.dump(out, f, indent=2)
    text = markdown(rows, comparisons, study.reference)
    with open(os.path.join(workdir, "study.md"), "w") as f:
        f.write(text)
    if rows:
        out["plots"] = plot(rows, study, workdir)
    out["markdown"] = text
    return out

