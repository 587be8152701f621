"""The paper's 13 scenes: TFDS names and lam (Pepe & Lasenby, Table 2).

Each per-scene config file (``configs/kings.py`` ...) is ``scene_config(<key>)``; the baseline configs
(``configs/posenet_beta.py:<key>``, ``configs/homoscedastic.py:<key>``) reuse the same table.
"""

from __future__ import annotations

import dataclasses

import ml_collections

from configs import default


@dataclasses.dataclass(frozen=True)
class Scene:
    """One benchmark scene.

    Attributes:
      dataset: TFDS name ``builder/config``.
      lam: the paper's lam for this scene (Table 2), metres.
      indoor: True for 7-Scenes (trained on at most 3000 frames in the paper).
      title: the scene's name as printed in the paper's Table 1.
      beta: PoseNet beta for the ``posenet_beta`` baseline, inside the ranges Kendall et al. (2015)
        report (250-2000 outdoor, 120-750 indoor).
    """

    dataset: str
    lam: float
    indoor: bool
    title: str
    beta: float


SCENES: dict[str, Scene] = {
    "kings": Scene("cambridge_landmarks/kings_college", 200.0, False, "King's College", 500.0),
    "old_hospital": Scene("cambridge_landmarks/old_hospital", 200.0, False, "Old Hospital", 500.0),
    "shop": Scene("cambridge_landmarks/shop_facade", 10.0, False, "Shop Façade", 500.0),
    "st_marys": Scene("cambridge_landmarks/st_marys_church", 200.0, False, "St Mary's Church", 500.0),
    "great_court": Scene("cambridge_landmarks/great_court", 200.0, False, "Great Court", 500.0),
    "street": Scene("cambridge_landmarks/street", 1000.0, False, "Street", 2000.0),
    "chess": Scene("seven_scenes/chess", 10.0, True, "Chess", 250.0),
    "fire": Scene("seven_scenes/fire", 10.0, True, "Fire", 250.0),
    "heads": Scene("seven_scenes/heads", 10.0, True, "Heads", 250.0),
    "office": Scene("seven_scenes/office", 10.0, True, "Office", 250.0),
    "pumpkin": Scene("seven_scenes/pumpkin", 10.0, True, "Pumpkin", 250.0),
    "redkitchen": Scene("seven_scenes/redkitchen", 10.0, True, "Red Kitchen", 250.0),
    "stairs": Scene("seven_scenes/stairs", 10.0, True, "Stairs", 250.0),
}

# The paper's 7-Scenes training subsample (section 4.1).
SEVEN_SCENES_MAX_TRAIN_FRAMES = 3000


def scene_config(key: str) -> ml_collections.ConfigDict:
    """Returns the paper's CGA-PoseNet config for scene ``key`` (a key of ``SCENES``).

    Paper settings: Inception v3 from ImageNet weights (the notebook's "paper" head on the 1000 logits,
    so the weight file with the top), 224x224, batch 64, 100 epochs, Adam 1e-4 with exponential decay,
    early stopping with patience 20, motor MSE, lam from Table 2.
    """
    if key not in SCENES:
        raise ValueError(f"unknown scene {key!r}: expected one of {sorted(SCENES)}")
    scene = SCENES[key]
    config = default.get_config()
    config.dataset = scene.dataset
    config.lam = scene.lam
    config.beta = scene.beta
    config.max_train_frames = SEVEN_SCENES_MAX_TRAIN_FRAMES if scene.indoor else 0
    config.model.head = "paper"
    config.model.pretrained_weights = default.KERAS_TOP_WEIGHTS
    return config


def scene_key_of_dataset(dataset: str) -> str | None:
    """Returns the ``SCENES`` key whose TFDS name is ``dataset``, or None."""
    for key, scene in SCENES.items():
        if scene.dataset == dataset:
            return key
    return None


def title(dataset: str) -> str:
    """The paper's name of the scene whose TFDS name is ``dataset`` (Table 1), else ``dataset`` itself."""
    key = scene_key_of_dataset(dataset)
    return SCENES[key].title if key else dataset
