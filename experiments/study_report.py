"""The loss study's report, made from its results directory alone (what ``experiments.study_lib`` wrote and
the repository keeps under ``docs/study/runs``): ``summary.json``, the curves (``curves_<scene>.png``; a
fine-tune's trials: ``<method>_<scene>.png``) and the tables.

``summary(study, results_dir)`` -> the dict of ``docs/study/summary.json``:
``{"scenes": {SCENE: {"mean_pose", "nearest_training_pose_oracle", "validation", "lam", "methods": {METHOD:
{"head", "steps", "trial_steps", "selected", "trials", "trial_results", "seeds", "median_position_m",
"median_rotation_deg", "curve", "converged", ...}}}}, "comparisons": [...], "wall_seconds"}`` (``steps``:
behind a final run's model, a fine-tune's start included; ``trial_steps``: the same of a tuning trial). Methods: the regressors of the
study, ``retrieval_k<k>`` (retrieval in the reference method's features) and ``retrieval_k<k>@<method>`` (in
another regressor's). Comparisons (:mod:`experiments.study_stats`): the reference against every other
method, and each other regressor against retrieval in its own features, per scene and metric; Holm's
correction over all comparisons of one scene. Convergence (:func:`flat`): the last quarter of training
improves the seed-averaged validation median position by less than ``FLAT_TOLERANCE`` over the best
value before it, and the final value is at least ``TARGET_RATIO`` times better than the mean pose.
"""

from __future__ import annotations

import csv
import json
import os

import numpy as np

from experiments import rundir, study_lib, study_stats

FLAT_TOLERANCE = 0.05  # the last quarter may improve the best validation median position by less than this
TARGET_RATIO = 3.0  # every regressor at least this many times better than the mean pose (median position)
METRICS = {"position": "position_error_m", "rotation": "rotation_error_deg"}


def _read_errors(path: str) -> dict[str, np.ndarray]:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no frames")
    return {"image_path": np.array([r["image_path"] for r in rows], object),
            **{c: np.array([float(r[c]) for r in rows]) for c in rows[0] if c != "image_path"}}


def final_errors(results_dir: str, scene: str, method: str, seeds) -> dict[str, np.ndarray]:
    """Per-frame test errors of the method's final runs stacked over seeds: ``{column: (S, N)}`` (columns of
    ``test_errors.csv``: the regression's, ``retrieval_k<k>_*`` and ``nearest_training_pose_oracle_*``).

    Raises:
      ValueError: a seed's errors are missing, or the seeds' frames differ (names the file).
    """
    tables = []
    for seed in seeds:
        path = os.path.join(results_dir, scene, method, f"seed_{int(seed)}", study_lib.ERRORS_FILE)
        if not os.path.exists(path):
            raise ValueError(f"{path}: missing (has {scene}/{method} seed {seed} finished?)")
        tables.append(_read_errors(path))
        if list(tables[-1]["image_path"]) != list(tables[0]["image_path"]):
            raise ValueError(f"{path}: its test frames differ from seed {seeds[0]}'s")
    return {c: np.stack([t[c] for t in tables]) for c in tables[0] if c != "image_path"}


def seed_curve(results_dir: str, scene: str, method: str, seeds) -> list[dict]:
    """The validation curve averaged over the final seeds: ``[{"step", "median_position_m",
    "median_rotation_deg"}]`` at the steps every seed validated."""
    curves = [{r["step"]: r for r in rundir.read_validation_curve(os.path.join(results_dir, scene, method, f"seed_{int(s)}"))}
              for s in seeds]
    steps = sorted(set.intersection(*(set(c) for c in curves))) if curves else []
    return [{"step": step, **{k: float(np.mean([c[step][k] for c in curves]))
                              for k in ("median_position_m", "median_rotation_deg")}} for step in steps]


def flat(curve: list[dict], key: str = "median_position_m") -> dict:
    """``{"flat", "improvement_last_quarter"}``: how much the last quarter of the curve's steps improves on
    the best value before it (a fraction of that value; flat when below :data:`FLAT_TOLERANCE`)."""
    if len(curve) < 4:
        return {"flat": False, "improvement_last_quarter": None}
    last = curve[-1]["step"]
    before = [c[key] for c in curve if c["step"] <= 0.75 * last]
    after = [c[key] for c in curve if c["step"] > 0.75 * last]
    if not before or not after:
        return {"flat": False, "improvement_last_quarter": None}
    improvement = (min(before) - min(after)) / min(before)
    return {"flat": bool(improvement < FLAT_TOLERANCE), "improvement_last_quarter": float(improvement)}


def _method_entry(study, results_dir, scene, method, head) -> dict | None:
    finals = [study_lib.read_record(results_dir, scene, method, f"seed_{int(s)}")
              for s in study.seeds]
    trial_runs = _trial_records(study, results_dir, scene, method)
    if any(r is None for r in finals) or any(r is None for r in trial_runs):
        return None
    chosen = study_lib.select(trial_runs)
    curve = seed_curve(results_dir, scene, method, study.seeds)
    shape = flat(curve)
    val = [r["validation"] for r in finals]
    val_ratio = float(np.mean([v["mean_pose"]["median_position_m"] / v["median_position_m"] for v in val]))
    test_ratio = float(np.mean([r["test"]["mean_pose"]["median_position_m"] / r["test"]["median_position_m"]
                                for r in finals]))
    return {
        "head": head, "steps": _record_steps(study, method, finals[0]),
        "trial_steps": _record_steps(study, method, trial_runs[0]),
        "selected": trial_runs[chosen]["settings"], "selected_trial": chosen, "trials": len(trial_runs),
        "trial_results": [{"settings": r["settings"], "lam": _lam(study, method, r), "beta": _beta(study, method, r),
                           "validation": r["validation"]} for r in trial_runs],
        "seeds": [int(s) for s in study.seeds], "lam": _lam(study, method, finals[0]),
        "beta": _beta(study, method, finals[0]),
        "median_position_m": [r["test"]["median_position_m"] for r in finals],
        "median_rotation_deg": [r["test"]["median_rotation_deg"] for r in finals],
        "validation_median_position_m": [v["median_position_m"] for v in val],
        "validation_median_rotation_deg": [v["median_rotation_deg"] for v in val],
        "curve": f"docs/study/curves_{scene}.png", "curve_points": curve,
        "improvement_last_quarter": shape["improvement_last_quarter"], "flat": shape["flat"],
        "validation_ratio_to_mean_pose": val_ratio, "test_ratio_to_mean_pose": test_ratio,
        "converged": bool(shape["flat"] and val_ratio >= TARGET_RATIO),
        "train_seconds": float(sum(r["train_seconds"] + r.get("eval_seconds", 0.0) for r in finals + trial_runs)),
    }


def _lam(study, method: str, record: dict) -> float | None:
    """The ``lam`` (metres) a run of ``method`` used, or None when its network does not regress a motor
    (``outputs != "motor"``): the PoseNet losses never read ``lam``, though their configs carry one."""
    return record["lam"] if study.methods[method].outputs == "motor" else None


def _beta(study, method: str, record: dict) -> float | None:
    """The PoseNet beta a run of ``method`` used, or None when its loss has no beta (or its record,
    written before 2026-12-22, does not say)."""
    return record.get("beta") if study.methods[method].loss == "posenet_beta" else None


def _start_steps(study, method: str, record: dict) -> int:
    """Steps behind the start a run fine-tuned (0 for a run from scratch), as its record says."""
    if not study.methods[method].init_from:
        return 0
    found = record.get("start_steps")
    return int(found) if found is not None else int(study_lib.legacy_start_steps(study, method))


def _record_steps(study, method: str, record: dict) -> int:
    """Training steps behind a run's model, from its record: its own plus its start's."""
    return int(record["steps"]) + _start_steps(study, method, record)


def _retrieval_entry(study, base: dict, results_dir, scene, method, k) -> dict:
    finals = [study_lib.read_record(results_dir, scene, method, f"seed_{int(s)}")
              for s in study.seeds]
    return {"head": base["head"], "steps": base["steps"], "selected": base["selected"], "trials": base["trials"],
            "features_of": method, "seeds": base["seeds"],
            "median_position_m": [r["test"]["retrieval"][f"k{k}"]["median_position_m"] for r in finals],
            "median_rotation_deg": [r["test"]["retrieval"][f"k{k}"]["median_rotation_deg"] for r in finals],
            "curve": base["curve"], "converged": base["converged"]}


def scene_summary(study, results_dir: str, scene: str, partial: bool = False) -> dict | None:
    """The summary of one scene, or None while any of its runs is missing. ``partial``: a scene still
    running is summarised from its finished methods (``"complete": False``, ``"pending_methods"``), or
    None until the reference method has finished."""
    head = str(study.base.model.head)
    methods, pending = {}, []
    for method in study.order:
        entry = _method_entry(study, results_dir, scene, method, head)
        if entry is None:
            if not partial:
                return None
            pending.append(method)
            continue
        methods[method] = entry
    if study.reference not in methods:
        return None
    for method in [m for m in study.order if m in methods]:
        for k in study.retrieval_k:
            name = f"retrieval_k{k}" if method == study.reference else f"retrieval_k{k}@{method}"
            methods[name] = _retrieval_entry(study, methods[method], results_dir, scene, method, k)
    first = study_lib.read_record(results_dir, scene, study.reference, f"seed_{int(study.seeds[0])}")
    where = study.scenes[scene]
    val = first["validation"]
    return {
        "lam": _read_lam(results_dir, scene),
        "mean_pose": first["test"]["mean_pose"],
        "nearest_training_pose_oracle": first["test"]["oracle"],
        "validation": {"sequences": list(where.validation_sequences), "rule": where.validation_rule,
                       "frames": val["num_frames"], "train_frames": first.get("train_frames"),
                       "mean_pose": val["mean_pose"]},
        "test_frames": first["test"]["num_frames"],
        "complete": not pending, "pending_methods": pending,
        "methods": methods,
    }


def _read_lam(results_dir: str, scene: str) -> float | None:
    path = os.path.join(results_dir, scene, study_lib.LAMBDA_FILE)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return float(json.load(f)["lam"])


def _errors_of(study, results_dir, scene, name) -> dict[str, np.ndarray]:
    """``{"position": (S, N), "rotation": (S, N)}`` of a summary method name."""
    method, _, owner = name.partition("@")
    if method.startswith("retrieval_k"):
        owner = owner or study.reference
        columns = final_errors(results_dir, scene, owner, study.seeds)
        return {m: columns[f"{method}_{c}"] for m, c in METRICS.items()}
    columns = final_errors(results_dir, scene, method, study.seeds)
    return {m: columns[c] for m, c in METRICS.items()}


def comparisons(study, results_dir: str, scene: str, methods: dict) -> list[dict]:
    """The scene's paired comparisons (see the module docstring), with Holm's correction over them."""
    pairs = [(study.reference, m) for m in methods if m != study.reference]
    for method in study.order:
        if method != study.reference and method in methods:
            pairs += [(method, f"retrieval_k{k}@{method}") for k in study.retrieval_k]
    stats = study.statistics
    out = []
    for a, b in pairs:
        ea, eb = _errors_of(study, results_dir, scene, a), _errors_of(study, results_dir, scene, b)
        for metric in METRICS:
            result = study_stats.paired_bootstrap(ea[metric], eb[metric], int(stats.bootstrap_samples),
                                                  int(stats.bootstrap_seed))
            out.append({"scene": scene, "a": a, "b": b, "metric": metric, **result})
    adjusted, significant = study_stats.holm([c["p_value"] for c in out], float(stats.alpha))
    for c, p, s in zip(out, adjusted, significant):
        c["p_holm"], c["holm_significant"] = float(p), bool(s)
    return out


def summary(study, results_dir: str, partial: bool = False) -> dict:
    """The whole study's summary from ``results_dir``: scenes with missing runs are listed as pending, or,
    with ``partial``, summarised from their finished methods too (see :func:`scene_summary`)."""
    scenes, comps, pending = {}, [], []
    for scene in study.scenes:
        s = scene_summary(study, results_dir, scene, partial)
        if s is None or not s["complete"]:
            pending.append(scene)
        if s is None:
            continue
        scenes[scene] = s
        comps += comparisons(study, results_dir, scene, s["methods"])
    return {"scenes": scenes, "comparisons": comps, "pending_scenes": pending,
            "wall_seconds": {scene: sum(m.get("train_seconds", 0.0) for m in s["methods"].values())
                             for scene, s in scenes.items()}}


def plot_curves(study, results_dir: str, scene: str, path: str, methods=None) -> str:
    """``path``: the scene's validation median position and rotation against training step, every method
    (or those of ``methods``; seed mean, thick; each seed, thin), a fine-tune drawn after the steps of its
    start; the mean pose's validation medians dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    mean_pose = None
    for i, method in enumerate(study.order):
        if methods is not None and method not in methods:
            continue
        colour, offset = f"C{i}", 0
        for seed in study.seeds:
            directory = os.path.join(results_dir, scene, method, f"seed_{int(seed)}")
            record = study_lib.read_record(results_dir, scene, method, f"seed_{int(seed)}") or {}
            offset = _start_steps(study, method, record) if record else offset
            points = rundir.read_validation_curve(directory)
            for ax, key in zip(axes, ("median_position_m", "median_rotation_deg")):
                ax.plot([offset + p["step"] for p in points], [p[key] for p in points], color=colour, lw=0.6, alpha=0.5)
            mean_pose = mean_pose or record.get("validation", {}).get("mean_pose")
        curve = seed_curve(results_dir, scene, method, study.seeds)
        for ax, key in zip(axes, ("median_position_m", "median_rotation_deg")):
            ax.plot([offset + p["step"] for p in curve], [p[key] for p in curve], color=colour, lw=2, label=method)
    for ax, key, unit in zip(axes, ("median_position_m", "median_rotation_deg"), ("position (m)", "rotation (°)")):
        if mean_pose:
            ax.axhline(mean_pose[key], color="grey", ls="--", lw=1, label="mean pose")
        ax.set_yscale("log")
        ax.set_xlabel("training step")
        ax.set_ylabel(f"validation median {unit}")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{scene}: validation medians while training (final runs, seeds {list(study.seeds)})")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_fine_tune(study, results_dir: str, scene: str, method: str, path: str) -> str:
    """``path``: a fine-tune's trials (one colour per setting) through its steps, validation (solid) and
    its monitored training frames (dashed), median position and rotation, from its start's validation
    medians at step 0 (the selected trial of the method it starts from)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    entry = study.methods[method]
    start = study_lib.read_record(results_dir, scene, entry.init_from,
                                  f"trial_{study_lib.select(_trial_records(study, results_dir, scene, entry.init_from))}")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for i, settings in enumerate(study_lib.trials(study, method)):
        points = rundir.read_validation_curve(os.path.join(results_dir, scene, method, f"trial_{i}"))
        label = ", ".join(f"{k.split('.')[-1]} {v:g}" for k, v in settings.items())
        for ax, key in zip(axes, ("median_position_m", "median_rotation_deg")):
            steps = [0] + [p["step"] for p in points]
            ax.plot(steps, [start["validation"][key]] + [p[key] for p in points], color=f"C{i}", lw=1.8,
                    label=f"{label} (validation)")
            if points and f"train_{key}" in points[0]:
                ax.plot(steps[1:], [p[f"train_{key}"] for p in points], color=f"C{i}", lw=1.2, ls="--",
                        label=f"{label} (training frames)")
    for ax, unit in zip(axes, ("position (m)", "rotation (°)")):
        ax.set_xlabel(f"{method} step (from {entry.init_from}'s selected trial at step 0)")
        ax.set_ylabel(f"median {unit}")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{scene}: the {method} fine-tune's trials, validation and training frames")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _trial_records(study, results_dir: str, scene: str, method: str) -> list[dict]:
    return [study_lib.read_record(results_dir, scene, method, f"trial_{i}")
            for i in range(len(study_lib.trials(study, method)))]


def _fmt(values, digits=2) -> str:
    values = [float(v) for v in values]
    return f"{np.mean(values):.{digits}f} ({', '.join(f'{v:.{digits}f}' for v in values)})"


def _ratio(method: dict) -> str:
    ratio = method.get("validation_ratio_to_mean_pose")
    return "-" if ratio is None else f"{ratio:.1f}"


def markdown(out: dict) -> str:
    """The study's tables: per scene the trials, the final medians (mean over seeds, then each seed) and
    the comparisons with their intervals and Holm-adjusted p-values."""
    lines = []
    for scene, s in out["scenes"].items():
        if not s.get("complete", True):
            lines += [f"### {scene} (still running: {', '.join(s['pending_methods'])} not finished)", ""]
        else:
            lines += [f"### {scene}", ""]
        lines += [f"lam (lambda_analysis): {s['lam']}; mean pose {s['mean_pose']['median_position_m']:.2f} m "
                  f"/ {s['mean_pose']['median_rotation_deg']:.1f}°; oracle {s['nearest_training_pose_oracle']['median_position_m']:.2f} m "
                  f"/ {s['nearest_training_pose_oracle']['median_rotation_deg']:.1f}°; {s['test_frames']} test frames", "",
                  "Trials (tuning seed, validation medians; * selected):", "",
                  "| method | settings | lam | beta | validation position (m) | validation rotation (°) | score |",
                  "|---|---|---|---|---|---|---|"]
        for method, m in s["methods"].items():
            for i, t in enumerate(m.get("trial_results", [])):
                star = " *" if i == m["selected_trial"] else ""
                v = t["validation"]
                beta = "-" if t.get("beta") is None else f"{t['beta']:.3g}"
                lam = "-" if t.get("lam") is None else f"{t['lam']:g}"
                lines.append(f"| {method}{star} | {t['settings']} | {lam} | {beta} | {v['median_position_m']:.2f} | "
                             f"{v['median_rotation_deg']:.2f} | {v['score']:.3f} |")
        lines += ["", "Final runs (test medians, mean over seeds and each seed):", "",
                  "| method | steps | position (m) | rotation (°) | validation position (m) | x mean pose (val) | last-quarter gain | converged |",
                  "|---|---|---|---|---|---|---|---|"]
        for method, m in s["methods"].items():
            gain = m.get("improvement_last_quarter")
            lines.append(f"| {method} | {m['steps']} | {_fmt(m['median_position_m'])} | {_fmt(m['median_rotation_deg'])} | "
                         f"{_fmt(m['validation_median_position_m']) if 'validation_median_position_m' in m else '-'} | "
                         f"{_ratio(m)} | "
                         f"{'-' if gain is None else f'{100 * gain:.1f} %'} | {m['converged']} |")
        lines += ["", "Comparisons (difference a - b of seed-mean medians, 95 % paired hierarchical bootstrap interval, "
                  "Holm over this scene):", "",
                  "| a | b | metric | difference | 95 % interval | p | p (Holm) | called |", "|---|---|---|---|---|---|---|---|"]
        for c in [c for c in out["comparisons"] if c["scene"] == scene]:
            unit = "m" if c["metric"] == "position" else "°"
            lines.append(f"| {c['a']} | {c['b']} | {c['metric']} | {c['difference']:+.2f} {unit} | "
                         f"[{c['ci95'][0]:+.2f}, {c['ci95'][1]:+.2f}] | {c['p_value']:.4f} | {c['p_holm']:.4f} | "
                         f"{'yes' if c['holm_significant'] else 'no'} |")
        lines.append("")
    return "\n".join(lines)


def write(study, results_dir: str, out_dir: str, partial: bool = False) -> dict:
    """Writes ``out_dir/summary.json``, ``out_dir/tables.md`` and ``out_dir/curves_<scene>.png`` from
    ``results_dir`` (``partial``: see :func:`summary`); returns the summary (with ``"markdown"``)."""
    out = summary(study, results_dir, partial)
    os.makedirs(out_dir, exist_ok=True)
    for scene, s in out["scenes"].items():
        plot_curves(study, results_dir, scene, os.path.join(out_dir, f"curves_{scene}.png"), list(s["methods"]))
        for method in [m for m in study.order if m in s["methods"] and study.methods[m].init_from]:
            plot_fine_tune(study, results_dir, scene, method, os.path.join(out_dir, f"{method}_{scene}.png"))
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump(out, f, indent=2)
    text = markdown(out)
    with open(os.path.join(out_dir, "tables.md"), "w") as f:
        f.write(text)
    out["markdown"] = text
    return out
