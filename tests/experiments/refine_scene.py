"""A small rendered courtyard for the refinement tests: ``refine_scene/courtyard_stride6``.

Registered as ``refine_scene`` when imported: the synthetic courtyard (``datasets.synthetic_scene``)
with every 6th frame of each walk kept (250 training frames on 20 walks, 59 test frames), the same
pixels, poses and intrinsics as those frames of ``synthetic_scene/courtyard``. Textured enough for SIFT,
small enough to render and map in a test session.
"""

from __future__ import annotations

import dataclasses
import os

from etils import epath

from datasets.synthetic_scene import synthetic_scene_dataset_builder as ssb

STRIDE = 6
CONFIG = dataclasses.replace(ssb.COURTYARD, name=f"courtyard_stride{STRIDE}", frame_stride=STRIDE)
NAME = f"refine_scene/{CONFIG.name}"


class RefineScene(ssb.Builder):
    """``synthetic_scene``'s builder with one strided courtyard config (see the module docstring)."""

    BUILDER_CONFIGS = [CONFIG]
    pkg_dir_path = epath.Path(os.path.dirname(ssb.__file__))  # its README and citations (TFDS reads them there)
