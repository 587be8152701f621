"""Entry points (``python -m experiments.<command>``) and their libraries, a folder per role.

``core`` (config check, CLI helpers, runtime, sharding, run directory, checkpointing) <- ``training``,
``inference`` (the one restored run and its estimates) <- ``evaluation`` <- ``own_scene`` <- ``studies``;
a module imports only from its own layer or lower ones (``tests/test_layers.py``).

This package imports ``cga``, ``posenet`` and our ``datasets``. The name ``datasets`` is also that of
the Hugging Face distribution: when it is installed and comes first on ``sys.path``, ``import datasets``
would load it instead of ours, and fail later with a confusing error. This check fails at once instead.
"""

from __future__ import annotations

import importlib.util
import os

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def check_datasets_package() -> None:
    """Raises ImportError unless ``import datasets`` resolves to this project's ``datasets`` package.

    Ours sits next to ``experiments`` (in the source tree or an installed copy) and holds ``features.py``.
    """
    spec = importlib.util.find_spec("datasets")
    folder = os.path.dirname(spec.origin) if spec is not None and spec.origin else None
    ours = os.path.join(_ROOT, "datasets")
    if folder is None or os.path.realpath(folder) != os.path.realpath(ours) or not os.path.exists(
            os.path.join(folder, "features.py")):
        found = spec.origin if spec is not None else "nothing"
        raise ImportError(
            f"`import datasets` resolves to {found}, not cga-posenet's datasets package ({ours}). Another "
            "package named `datasets` (most likely Hugging Face's `pip install datasets`) shadows ours. Fix: "
            "run from the repository root (python -m experiments.train ...), or use a virtual environment "
            "without it (`pip uninstall datasets`), or put this repository first on PYTHONPATH.")


check_datasets_package()

from experiments.inference.run import Run, load_run  # noqa: E402  (after the check: it imports datasets)

__all__ = ["Run", "load_run", "check_datasets_package"]
