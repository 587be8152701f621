"""``python -m experiments.build_map --workdir=RUN --out=MAP_DIR`` (or ``--config=CONFIG`` in place of
``--workdir``): the map that ``localize --refine`` and ``evaluate --refine`` refine poses on.

SIFT features of every training frame as stored, matched between frames whose known poses see the same
place, triangulated with those poses, written as a COLMAP model with its feature database and a report
(``map.json``): ``experiments.refinement.mapping``, docs/refinement.md. With ``--workdir`` the run's
dataset and training split (its validation frames are left out, as training left them out) and its
``config.refinement``; with ``--config`` those of the config file. ``--overwrite`` replaces a map built
earlier in ``--out`` (only its own files); any other non-empty folder is refused before any work.
From Python: ``experiments.refinement.mapping.build_map(config, out_dir)`` or ``build_map_for_run(workdir,
out_dir)``.
"""

from __future__ import annotations

from absl import app, flags

from experiments.core import cli
from experiments.refinement import mapping

_CONFIG = cli.define_config_file("config", None, "Config file whose dataset's training split is mapped "
                                 "(instead of --workdir).", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "An experiments.train run: map its dataset's training split.")
_OUT = flags.DEFINE_string("out", None, "The map directory (new, empty, or a map built earlier with --overwrite).")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace the map already in --out (its own files only).")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    if (_WORKDIR.value is None) == (_CONFIG.value is None):
        raise app.UsageError("give exactly one of --workdir (a run) and --config (a config file)")
    try:
        if _WORKDIR.value is not None:
            report = mapping.build_map_for_run(_WORKDIR.value, _OUT.value, overwrite=_OVERWRITE.value)
        else:
            report = mapping.build_map(_CONFIG.value, _OUT.value, overwrite=_OVERWRITE.value)
    except ValueError as err:
        raise app.UsageError(str(err)) from None
    print(f"map of {report['dataset']}: {report['frames']} frames, {report['points']} points, mean track "
          f"{report['mean_track_length']:.2f}, reprojection {report['reprojection_error_px'] or float('nan'):.2f} px, "
          f"{report['seconds']:.0f} s -> {_OUT.value}")


if __name__ == "__main__":
    flags.mark_flags_as_required(["out"])
    app.run(main)
