"""``python -m experiments.study --study=configs/studies/losses.py --workdir=DIR [--scenes=courtyard,room]``.

Runs the study's tuning trials and final runs, one scene after another (``DIR/<scene>/<method>/...``; a
killed study continues where it stopped, from what ``--results_dir`` holds), then writes the summary, the
tables and the curves (:mod:`experiments.studies.losses.runner`, :mod:`experiments.studies.losses.report`). ``--report_only``
only rewrites the report from ``--results_dir``; ``--partial`` adds the finished methods of a scene
still running; ``--block_length`` only fixes each scene's bootstrap block length from validation errors
(before the final runs: the protocol). Run it from a fixed commit (a ``git worktree``) with the
workdir outside the work tree, and commit ``--results_dir`` as runs finish.
"""

from __future__ import annotations

from absl import app, flags

from experiments.core import cli
from experiments.studies.losses import runner
from experiments.studies.losses import report as study_report

_STUDY = cli.define_config_file("study", None, "Study config file (configs/studies/*.py).", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory of the study's runs (checkpoints, reports).")
_RESULTS = flags.DEFINE_string("results_dir", "docs/study/runs", "Where each finished run's small outputs go.")
_REPORT = flags.DEFINE_string("report_dir", "docs/study", "Where summary.json, tables.md and the curves go.")
_SCENES = flags.DEFINE_list("scenes", None, "Scenes to run (default: every scene of the study).")
_REPORT_ONLY = flags.DEFINE_bool("report_only", False, "Only write the report from --results_dir.")
_BLOCK_LENGTH = flags.DEFINE_bool("block_length", False, "Only fix each scene's bootstrap block length from the "
                                  "validation errors of study.block_length_from (retrained where missing), "
                                  "writing <results_dir>/<scene>/block_length.json.")
_PARTIAL = flags.DEFINE_bool("partial", False, "Also report a scene still running, from its finished methods "
                             "(marked \"complete\": false in summary.json).")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    study = _STUDY.value
    if not _REPORT_ONLY.value:
        if not _WORKDIR.value:
            raise app.UsageError("--workdir is required unless --report_only")
        runs = runner.Study(study, _WORKDIR.value, _RESULTS.value)
        for scene in _SCENES.value or list(study.scenes):
            if _BLOCK_LENGTH.value:
                print(f"{scene}: block length {runs.block_length(scene)['block']} frames")
            else:
                runs.run_scene(scene)
        if _BLOCK_LENGTH.value:
            return
    out = study_report.write(study, _RESULTS.value, _REPORT.value, _PARTIAL.value)
    print(out["markdown"])
    if out["pending_scenes"]:
        print(f"not yet finished: {', '.join(out['pending_scenes'])}")


if __name__ == "__main__":
    flags.mark_flags_as_required(["study"])
    app.run(main)
