"""``python -m experiments.export --workdir=DIR --out=model.jaxexport [--checkpoint=best|latest|STEP]
[--platforms=cpu,cuda] [--saved_model=DIR]``: a trained run as one file that runs without this project.

What the file holds, its ``.json`` companion and the SavedModel: :mod:`experiments.inference.exporter`, which does
the work (:func:`experiments.inference.exporter.export_workdir`).
"""

from __future__ import annotations

import os

from absl import app, flags

from experiments.inference.exporter import PLATFORMS, export_workdir, metadata_path

_WORKDIR = flags.DEFINE_string("workdir", None, "Directory of an experiments.train run.")
_OUT = flags.DEFINE_string("out", None, "File to write the exported function to (and <out>.json beside it).")
_CHECKPOINT = flags.DEFINE_string("checkpoint", None, "best | latest | STEP (default: config.eval_checkpoint).")
_PLATFORMS = flags.DEFINE_string("platforms", "", f"Comma-separated, among {PLATFORMS} (default: this backend).")
_SAVED_MODEL = flags.DEFINE_string("saved_model", "", "Also write a TensorFlow SavedModel to this directory.")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    meta = export_workdir(_WORKDIR.value, _OUT.value, _CHECKPOINT.value, _PLATFORMS.value, _SAVED_MODEL.value or None)
    size = os.path.getsize(_OUT.value)
    extra = f", SavedModel -> {meta['saved_model']['path']}" if meta["saved_model"] else ""
    print(f"{meta['dataset']} ({meta['checkpoint']['kind']} checkpoint, step {meta['checkpoint']['step']}) for "
          f"{','.join(meta['platforms'])}: {size / 2**20:.1f} MiB -> {_OUT.value} (+ {metadata_path(_OUT.value)}"
          f"{extra})")


if __name__ == "__main__":
    flags.mark_flags_as_required(["workdir", "out"])
    app.run(main)
