"""The loss study's report, made from its results directory alone (what ``experiments.studies.losses.runner`` wrote and
the repository keeps under ``docs/study/runs``): ``summary.json``, the curves (``curves_<scene>.png``; a
fine-tune's trials: ``<method>_<scene>.png``) and the tables.

``summary(study, results_dir)`` -> the dict of ``docs/study/summary.json``:
``{"scenes": {SCENE: {"mean_pose", "nearest_training_pose_oracle", "validation", "lam", "block_length",
"methods": {METHOD: {"head", "steps", "trial_steps", "selected", "selected_interior", "trials",
"trial_results", "seeds", "median_position_m", "median_rotation_deg", "curve", "converged_position",
"converged_rotation", "converged", ...}}}}, "comparisons": [...], "wall_seconds"}`` (``steps``: behind a
final run's model, a fine-tune's start included; ``trial_steps``: the same of a tuning trial). Methods:
the regressors of the study, ``retrieval_k<k>`` (retrieval in the reference method's features) and
``retrieval_k<k>@<method>`` (in another regressor's trained from scratch).

Comparisons (:mod:`experiments.studies.statistics`), per scene and metric, each ``{"scene", "a", "b", "metric",
"family", "difference", "ci95", "p_value", "block", "ci95_iid", "p_value_iid", "seed_level_p", "p_holm",
"holm_significant"}``: the ``primary`` family is ``study.primary``; the ``secondary`` family is every
regressor trained from scratch against retrieval in its own features, and each fine-tune against its
start (the change the fine-tune makes). ``ci95`` and ``p_value`` come from the block bootstrap (seeds,
then blocks of the scene's ``block_length`` test frames within each walk); ``ci95_iid`` from resampling
frames one by one, for comparison; Holm's correction runs over each family of a scene on its own.

Convergence (:func:`flat`, ``study.convergence``), for position and rotation alike: the last quarter of
training improves the seed-averaged validation median by less than ``flat_tolerance`` of the best value
before it, and the final value is at least ``target_ratio`` times better than the mean pose's.
"""

from __future__ import annotations

import json
import os

import numpy as np

from experiments.evaluation import plots
from experiments.core import rundir
from experiments.studies.losses import runner
from experiments.studies.losses import grid
from experiments.studies.losses import records
from experiments.studies import statistics

METRICS = {"position": "position_error_m", "rotation": "rotation_error_deg"}
CURVE_KEYS = {"position": "median_position_m", "rotation": "median_rotation_deg"}


def reader(study, results_dir: str) -> runner.Study:
    """A :class:`experiments.studies.losses.runner.Study` that only reads ``results_dir`` (names, records, selection)."""
    return runner.Study(study, results_dir, results_dir)


def final_errors(results_dir: str, scene: str, method: str, names) -> dict[str, np.ndarray]:
    """Per-frame test errors of the method's final runs ``names`` stacked over seeds: ``{column: (S, N)}``
    (columns of ``test_errors.csv``: the regression's, ``retrieval_k<k>_*`` and
    ``nearest_training_pose_oracle_*``), plus ``"walks"`` ``(N,)``; frames sorted by image path, so that
    each walk's frames are consecutive and in order.

    Raises:
      ValueError: a seed's errors are missing, or the seeds' frames differ (names the file).
    """
    tables = []
    for name in names:
        path = os.path.join(results_dir, scene, method, name, records.ERRORS_FILE)
        if not os.path.exists(path):
            raise ValueError(f"{path}: missing (has {scene}/{method}/{name} finished?)")
        tables.append(records.read_errors(path))
        if list(tables[-1]["image_path"]) != list(tables[0]["image_path"]):
            raise ValueError(f"{path}: its test frames differ from {names[0]}'s")
    order = np.argsort(tables[0]["image_path"].astype(str), kind="stable")
    out = {c: np.stack([t[c] for t in tables])[:, order] for c in tables[0] if c != "image_path"}
    out["walks"] = np.array([records.walk_of(p) for p in tables[0]["image_path"][order]], object)
    return out


def seed_curve(results_dir: str, scene: str, method: str, names) -> list[dict]:
    """The validation curve averaged over the final runs ``names``: ``[{"step", "median_position_m",
    "median_rotation_deg"}]`` at the steps every seed validated."""
    curves = [{r["step"]: r for r in rundir.read_validation_curve(os.path.join(results_dir, scene, method, n))}
              for n in names]
    steps = sorted(set.intersection(*(set(c) for c in curves))) if curves else []
    return [{"step": step, **{k: float(np.mean([c[step][k] for c in curves])) for k in CURVE_KEYS.values()}}
            for step in steps]


def flat(curve: list[dict], key: str = "median_position_m", tolerance: float = 0.05) -> dict:
    """``{"flat", "improvement_last_quarter"}``: how much the last quarter of the curve's steps improves on
    the best value of ``key`` before it (a fraction of that value; flat when below ``tolerance``)."""
    if len(curve) < 4:
        return {"flat": False, "improvement_last_quarter": None}
    last = curve[-1]["step"]
    before = [c[key] for c in curve if c["step"] <= 0.75 * last]
    after = [c[key] for c in curve if c["step"] > 0.75 * last]
    if not before or not after:
        return {"flat": False, "improvement_last_quarter": None}
    improvement = (min(before) - min(after)) / min(before)
    return {"flat": bool(improvement < tolerance), "improvement_last_quarter": float(improvement)}


def convergence(study, curve: list[dict], finals: list[dict]) -> dict:
    """Per metric: the curve's last-quarter gain (:func:`flat`), the final runs' validation ratio to the
    mean pose, and whether both pass ``study.convergence``; ``converged`` when both metrics do."""
    rule = study.convergence
    out = {}
    for metric, key in CURVE_KEYS.items():
        shape = flat(curve, key, float(rule.flat_tolerance))
        ratio = float(np.mean([r["validation"]["mean_pose"][key] / r["validation"][key] for r in finals]))
        suffix = "" if metric == "position" else "_rotation"
        out[f"improvement_last_quarter{suffix}"] = shape["improvement_last_quarter"]
        out[f"flat{suffix}"] = shape["flat"]
        out[f"validation{suffix}_ratio_to_mean_pose" if suffix else "validation_ratio_to_mean_pose"] = ratio
        out[f"converged_{metric}"] = bool(shape["flat"] and ratio >= float(rule.target_ratio))
    out["converged"] = bool(out["converged_position"] and out["converged_rotation"])
    return out


def _method_entry(study, results_dir, scene, method, head) -> dict | None:
    runs = reader(study, results_dir)
    try:
        trial_runs = runs.trial_records(scene, method)
    except ValueError:  # a trial (of the method or of its start) has not run
        return None
    names = runs.final_names(scene, method)
    finals = [runs.record(scene, method, n) for n in names]
    if any(r is None for r in finals):
        return None
    chosen, settings = runs.selected(scene, method)
    curve = seed_curve(results_dir, scene, method, names)
    val = [r["validation"] for r in finals]
    test_ratio = float(np.mean([r["test"]["mean_pose"]["median_position_m"] / r["test"]["median_position_m"]
                                for r in finals]))
    entry = {
        "head": head, "steps": _record_steps(study, method, finals[0]),
        "trial_steps": _record_steps(study, method, trial_runs[0]),
        "selected": settings, "selected_trial": chosen, "selected_key": runs.selected_key(scene, method),
        "selected_interior": grid.selected_interior(study, method, settings), "trials": len(trial_runs),
        "trial_results": [{"settings": r["settings"], "name": n, "lam": _lam(study, method, r),
                           "beta": _beta(study, method, r), "validation": r["validation"],
                           "diverged": r.get("diverged")}
                          for n, r in zip(runs.trial_names(scene, method), trial_runs)],
        "seeds": [int(s) for s in study.seeds], "final_runs": names, "lam": _lam(study, method, finals[0]),
        "beta": _beta(study, method, finals[0]),
        "median_position_m": [r["test"]["median_position_m"] for r in finals],
        "median_rotation_deg": [r["test"]["median_rotation_deg"] for r in finals],
        "validation_median_position_m": [v["median_position_m"] for v in val],
        "validation_median_rotation_deg": [v["median_rotation_deg"] for v in val],
        "curve": f"docs/study/curves_{scene}.png", "curve_points": curve,
        **convergence(study, curve, finals), "test_ratio_to_mean_pose": test_ratio,
        "train_seconds": float(sum(r["train_seconds"] + r.get("eval_seconds", 0.0) for r in finals + trial_runs)),
    }
    return entry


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
    return int(found) if found is not None else int(grid.legacy_start_steps(study, method))


def _record_steps(study, method: str, record: dict) -> int:
    """Training steps behind a run's model, from its record: its own plus its start's."""
    return int(record["steps"]) + _start_steps(study, method, record)


def _retrieval_entry(study, base: dict, results_dir, scene, method, k) -> dict:
    finals = [records.read_record(results_dir, scene, method, n) for n in base["final_runs"]]
    return {"head": base["head"], "steps": base["steps"], "selected": base["selected"], "trials": base["trials"],
            "features_of": method, "seeds": base["seeds"], "final_runs": base["final_runs"],
            "median_position_m": [r["test"]["retrieval"][f"k{k}"]["median_position_m"] for r in finals],
            "median_rotation_deg": [r["test"]["retrieval"][f"k{k}"]["median_rotation_deg"] for r in finals],
            "curve": base["curve"], "converged": base["converged"]}


def retrieval_name(study, method: str, k: int) -> str:
    """The summary's name of retrieval with ``k`` neighbours in ``method``'s features."""
    return f"retrieval_k{k}" if method == study.reference else f"retrieval_k{k}@{method}"


def _fine_tune_start(study, methods: dict, method: str) -> None:
    """Adds to a fine-tune's entry its start's convergence (``"start"``), judged on the start's own curve."""
    start = study.methods[method].init_from
    if start and start in methods:
        methods[method]["start"] = {"method": start, **{k: methods[start][k] for k in
                                                         ("converged_position", "converged_rotation", "converged",
                                                          "improvement_last_quarter",
                                                          "improvement_last_quarter_rotation")}}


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
        _fine_tune_start(study, methods, method)
        if study.methods[method].init_from:
            continue
        for k in study.retrieval_k:
            methods[retrieval_name(study, method, k)] = _retrieval_entry(study, methods[method], results_dir,
                                                                          scene, method, k)
    first = records.read_record(results_dir, scene, study.reference, methods[study.reference]["final_runs"][0])
    where = study.scenes[scene]
    val = first["validation"]
    return {
        "lam": _read_lam(results_dir, scene),
        "block_length": int(where.block_length),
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
    path = os.path.join(results_dir, scene, records.LAMBDA_FILE)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return float(json.load(f)["lam"])


def _errors_of(study, results_dir, scene, methods: dict, name) -> dict[str, np.ndarray]:
    """``{"position": (S, N), "rotation": (S, N), "walks": (N,)}`` of a summary method name."""
    method, _, owner = name.partition("@")
    if method.startswith("retrieval_k"):
        owner = owner or study.reference
        columns = final_errors(results_dir, scene, owner, methods[owner]["final_runs"])
        return {"walks": columns["walks"], **{m: columns[f"{method}_{c}"] for m, c in METRICS.items()}}
    columns = final_errors(results_dir, scene, method, methods[method]["final_runs"])
    return {"walks": columns["walks"], **{m: columns[c] for m, c in METRICS.items()}}


def comparison_pairs(study, methods: dict) -> list[tuple[str, str, str]]:
    """``(a, b, family)`` of a scene's comparisons among the summarised ``methods`` (the module docstring)."""
    pairs = [(a, b, "primary") for a, b in study.primary if a in methods and b in methods]
    for method in [m for m in study.order if m in methods]:
        start = study.methods[method].init_from
        if start:
            if start in methods:
                pairs.append((method, start, "secondary"))
            continue
        pairs += [(method, retrieval_name(study, method, k), "secondary") for k in study.retrieval_k]
    return pairs


def comparisons(study, results_dir: str, scene: str, methods: dict) -> list[dict]:
    """The scene's paired comparisons (see the module docstring), Holm-corrected within each family."""
    block = int(study.scenes[scene].block_length)
    if block < 1:
        raise ValueError(f"study: the {scene} block length is {block}: fix it from validation errors first "
                         "(python -m experiments.study --block_length) and write it in the study config")
    stats = study.statistics
    samples, seed = int(stats.bootstrap_samples), int(stats.bootstrap_seed)
    out = []
    for a, b, family in comparison_pairs(study, methods):
        ea, eb = (_errors_of(study, results_dir, scene, methods, n) for n in (a, b))
        for metric in METRICS:
            result = statistics.paired_block_bootstrap(ea[metric], eb[metric], ea["walks"], block, samples, seed)
            iid = statistics.paired_bootstrap(ea[metric], eb[metric], samples, seed)
            seeds = statistics.seed_level_t_test(ea[metric], eb[metric])
            out.append({"scene": scene, "a": a, "b": b, "metric": metric, "family": family, **result,
                        "ci95_iid": iid["ci95"], "p_value_iid": iid["p_value"], "seed_level_p": seeds["p_value"],
                        "seed_level_t": seeds["t"]})
    for family in ("primary", "secondary"):
        members = [c for c in out if c["family"] == family]
        if not members:
            continue
        adjusted, significant = statistics.holm([c["p_value"] for c in members], float(stats.alpha))
        for c, p, s in zip(members, adjusted, significant):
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


def _figure():
    return plots.plt.subplots(1, 2, figsize=(12, 4.5))


def plot_curves(study, results_dir: str, scene: str, path: str, methods: dict) -> str:
    """``path``: the scene's validation median position and rotation against training step, every
    regressor of the summary's ``methods`` (seed mean, thick; each seed, thin), a fine-tune drawn after the
    steps of its start; the mean pose's validation medians dashed."""
    fig, axes = _figure()
    mean_pose = None
    for i, method in enumerate(study.order):
        if method not in methods:
            continue
        colour, offset, names = f"C{i}", 0, methods[method]["final_runs"]
        for name in names:
            record = records.read_record(results_dir, scene, method, name) or {}
            offset = _start_steps(study, method, record) if record else offset
            points = rundir.read_validation_curve(os.path.join(results_dir, scene, method, name))
            for ax, key in zip(axes, CURVE_KEYS.values()):
                ax.plot([offset + p["step"] for p in points], [p[key] for p in points], color=colour, lw=0.6, alpha=0.5)
            mean_pose = mean_pose or record.get("validation", {}).get("mean_pose")
        curve = seed_curve(results_dir, scene, method, names)
        for ax, key in zip(axes, CURVE_KEYS.values()):
            ax.plot([offset + p["step"] for p in curve], [p[key] for p in curve], color=colour, lw=2, label=method)
    for ax, key, unit in zip(axes, CURVE_KEYS.values(), ("position (m)", "rotation (°)")):
        if mean_pose:
            ax.axhline(mean_pose[key], color="grey", ls="--", lw=1, label="mean pose")
        ax.set_yscale("log")
        ax.set_xlabel("training step")
        ax.set_ylabel(f"validation median {unit}")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{scene}: validation medians while training (final runs, seeds {list(study.seeds)})")
    return plots.save_figure(fig, path, dpi=110)


def plot_fine_tune(study, results_dir: str, scene: str, method: str, path: str) -> str:
    """``path``: a fine-tune's trials (one colour per setting) through its steps, validation (solid) and
    its monitored training frames (dashed), median position and rotation, from its start's validation
    medians at step 0 (the selected trial of the method it starts from)."""
    entry, runs = study.methods[method], reader(study, results_dir)
    start = runs.trial_records(scene, entry.init_from)[runs.selected(scene, entry.init_from)[0]]
    fig, axes = _figure()
    for i, (name, settings) in enumerate(zip(runs.trial_names(scene, method), grid.trials(study, method))):
        points = rundir.read_validation_curve(os.path.join(results_dir, scene, method, name))
        label = ", ".join(f"{k.split('.')[-1]} {v:g}" for k, v in settings.items())
        for ax, key in zip(axes, CURVE_KEYS.values()):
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
    return plots.save_figure(fig, path, dpi=110)


def _fmt(values, digits=2) -> str:
    values = [float(v) for v in values]
    return f"{np.mean(values):.{digits}f} ({', '.join(f'{v:.{digits}f}' for v in values)})"


def _percent(value) -> str:
    return "-" if value is None else f"{100 * value:.1f} %"


def _trial_lines(s: dict) -> list[str]:
    lines = ["Trials (tuning seed, validation medians; * selected):", "",
             "| method | settings | lam | beta | validation position (m) | validation rotation (°) | score |",
             "|---|---|---|---|---|---|---|"]
    for method, m in s["methods"].items():
        for i, t in enumerate(m.get("trial_results", [])):
            star = " *" if i == m["selected_trial"] else ""
            v = t["validation"]
            beta = "-" if t.get("beta") is None else f"{t['beta']:.3g}"
            lam = "-" if t.get("lam") is None else f"{t['lam']:g}"
            note = " (diverged)" if t.get("diverged") else ""
            lines.append(f"| {method}{star} | {t['settings']}{note} | {lam} | {beta} | {v['median_position_m']:.2f} | "
                         f"{v['median_rotation_deg']:.2f} | {v['score']:.3f} |")
    return lines


def _final_lines(s: dict) -> list[str]:
    lines = ["Final runs (test medians, mean over seeds and each seed; last-quarter gain of the validation "
             "curve, position / rotation):", "",
             "| method | steps | selected inside its grid | position (m) | rotation (°) | validation position (m) | "
             "x mean pose (val) | last-quarter gain | converged (position / rotation) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for method, m in s["methods"].items():
        if "converged_position" in m:
            ratio = f"{m['validation_ratio_to_mean_pose']:.1f}"
            gain = f"{_percent(m['improvement_last_quarter'])} / {_percent(m['improvement_last_quarter_rotation'])}"
            converged = f"{m['converged_position']} / {m['converged_rotation']}"
            if "start" in m:
                converged += f" (start {m['start']['method']}: {m['start']['converged_position']} / " \
                             f"{m['start']['converged_rotation']})"
            interior, validation = str(m["selected_interior"]), _fmt(m["validation_median_position_m"])
        else:
            ratio = gain = converged = interior = validation = "-"
        lines.append(f"| {method} | {m['steps']} | {interior} | {_fmt(m['median_position_m'])} | "
                     f"{_fmt(m['median_rotation_deg'])} | {validation} | {ratio} | {gain} | {converged} |")
    return lines


def _comparison_lines(comparisons_of_scene: list[dict], block: int) -> list[str]:
    lines = [f"Comparisons (a - b of seed-mean medians; 95 % intervals: block bootstrap, blocks of {block} test "
             "frames within walks, and frames resampled one by one; Holm within each family of this scene; "
             "seed-level paired t-test beside):", "",
             "| family | a | b | metric | difference | 95 % interval (blocks) | 95 % interval (frames) | p | "
             "p (Holm) | seed-level p | called |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in comparisons_of_scene:
        unit = "m" if c["metric"] == "position" else "°"
        seed_p = "-" if c["seed_level_p"] is None else f"{c['seed_level_p']:.4f}"
        lines.append(f"| {c['family']} | {c['a']} | {c['b']} | {c['metric']} | {c['difference']:+.2f} {unit} | "
                     f"[{c['ci95'][0]:+.2f}, {c['ci95'][1]:+.2f}] | [{c['ci95_iid'][0]:+.2f}, {c['ci95_iid'][1]:+.2f}] | "
                     f"{c['p_value']:.4f} | {c['p_holm']:.4f} | {seed_p} | "
                     f"{'yes' if c['holm_significant'] else 'no difference detected'} |")
    return lines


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
                  f"/ {s['nearest_training_pose_oracle']['median_rotation_deg']:.1f}°; {s['test_frames']} test frames; "
                  f"bootstrap blocks of {s['block_length']} frames", ""]
        lines += _trial_lines(s) + [""] + _final_lines(s) + [""]
        lines += _comparison_lines([c for c in out["comparisons"] if c["scene"] == scene], s["block_length"]) + [""]
    return "\n".join(lines)


def write(study, results_dir: str, out_dir: str, partial: bool = False) -> dict:
    """Writes ``out_dir/summary.json``, ``out_dir/tables.md`` and ``out_dir/curves_<scene>.png`` from
    ``results_dir`` (``partial``: see :func:`summary`); returns the summary (with ``"markdown"``)."""
    out = summary(study, results_dir, partial)
    os.makedirs(out_dir, exist_ok=True)
    for scene, s in out["scenes"].items():
        plot_curves(study, results_dir, scene, os.path.join(out_dir, f"curves_{scene}.png"), s["methods"])
        for method in [m for m in study.order if m in s["methods"] and study.methods[m].init_from]:
            plot_fine_tune(study, results_dir, scene, method, os.path.join(out_dir, f"{method}_{scene}.png"))
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump(out, f, indent=2)
    text = markdown(out)
    with open(os.path.join(out_dir, "tables.md"), "w") as f:
        f.write(text)
    out["markdown"] = text
    return out
