"""``python -m experiments.study --study=configs/studies/losses.py --workdir=DIR [--collect_only]``.

Trains and evaluates every run of the study one after another (``DIR/<name>/seed_<k>``; a killed study
continues where it stopped and skips finished runs), then writes ``DIR/study.json``, ``DIR/study.md`` and
the plots (:mod:`experiments.study_lib`). ``--collect_only`` only collects what has finished.
"""

from __future__ import annotations

from absl import app, flags
from ml_collections import config_flags

from experiments import study_lib

_STUDY = config_flags.DEFINE_config_file("study", None, "Study config file (configs/studies/*.py).")
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory of the study's runs and tables.")
_COLLECT_ONLY = flags.DEFINE_bool("collect_only", False, "Only collect the finished runs' results.")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    study = _STUDY.value
    out = (study_lib.collect(study, _WORKDIR.value) if _COLLECT_ONLY.value
           else study_lib.run_study(study, _WORKDIR.value))
    print(out["markdown"])


if __name__ == "__main__":
    flags.mark_flags_as_required(["study", "workdir"])
    app.run(main)
