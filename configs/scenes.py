"""The paper's 13 scenes: TFDS names, lam and frame counts (Pepe & Lasenby, Table 2).

Each per-scene config file (``configs/kings.py`` ...) is ``scene_config(<key>)``: the paper's text. The
authors' notebook recipe is ``configs/notebook.py:<key>``; the baselines (``configs/posenet_beta.py:<key>``,
``configs/homoscedastic.py:<key>``, ``configs/reprojection.py:<key>``) reuse the same table.

Frame counts: Table 2 lists the training and test frames used per scene, and section 4.1 says that no more
than 1500 training frames were used for Cambridge. Street (1500/1500), Great Court (1000/1000), 7-Scenes
(1000/1000, Office 2000/2000, Red Kitchen 3000/1000) are Table 2's. For King's College, Old Hospital, Shop
Façade and St Mary's Church the official splits (1220/343, 895/182, 231/103, 1487/530) are all under the
cap and are used whole (our reading of Table 2 for these four). Great Court's test split has 760 frames,
fewer than Table 2's 1000, so the paper's Great Court test set cannot be the official split as it stands;
the cap of 1000 then keeps all 760 (and ``datasets.frames.select_frames`` says so). The caps take frames
evenly spaced in the canonical order after the cleaning policy, the training cap after the validation
frames are held out (Table 2's training count is what the network is trained on) (``config.max_train_frames``,
``config.max_test_frames``); ``--config.max_train_frames=0 --config.max_test_frames=0`` uses every frame.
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
      indoor: True for 7-Scenes (the notebook's early-stopping patience is 10 there, 20 outdoors).
      title: the scene's name as printed in the paper's Table 1.
      beta: PoseNet beta for the ``posenet_beta`` baseline, inside the ranges Kendall et al. (2015)
        report (250-2000 outdoor, 120-750 indoor).
      train_frames, test_frames: the frames used for training and testing (Table 2; see the module).
    """

    dataset: str
    lam: float
    indoor: bool
    title: str
    beta: float
    train_frames: int
    test_frames: int


SCENES: dict[str, Scene] = {
    "kings": Scene("cambridge_landmarks/kings_college", 200.0, False, "King's College", 500.0, 1220, 343),
    "old_hospital": Scene("cambridge_landmarks/old_hospital", 200.0, False, "Old Hospital", 500.0, 895, 182),
    "shop": Scene("cambridge_landmarks/shop_facade", 10.0, False, "Shop Façade", 500.0, 231, 103),
    "st_marys": Scene("cambridge_landmarks/st_marys_church", 200.0, False, "St Mary's Church", 500.0, 1487, 530),
    "great_court": Scene("cambridge_landmarks/great_court", 200.0, False, "Great Court", 500.0, 1000, 1000),
    "street": Scene("cambridge_landmarks/street", 1000.0, False, "Street", 2000.0, 1500, 1500),
    "chess": Scene("seven_scenes/chess", 10.0, True, "Chess", 250.0, 1000, 1000),
    "fire": Scene("seven_scenes/fire", 10.0, True, "Fire", 250.0, 1000, 1000),
    "heads": Scene("seven_scenes/heads", 10.0, True, "Heads", 250.0, 1000, 1000),
    "office": Scene("seven_scenes/office", 10.0, True, "Office", 250.0, 2000, 2000),
    "pumpkin": Scene("seven_scenes/pumpkin", 10.0, True, "Pumpkin", 250.0, 1000, 1000),
    "redkitchen": Scene("seven_scenes/redkitchen", 10.0, True, "Red Kitchen", 250.0, 3000, 1000),
    "stairs": Scene("seven_scenes/stairs", 10.0, True, "Stairs", 250.0, 1000, 1000),
}

#: The notebook's EarlyStopping patience (Cambridge, 7-Scenes).
NOTEBOOK_PATIENCE = {False: 20, True: 10}
#: Training sessions per network (paper section 4.2), early stopping only in the last.
PAPER_TRAINING_SESSIONS = 3


def scene_config(key: str) -> ml_collections.ConfigDict:
    """Returns the paper's CGA-PoseNet config for scene ``key`` (a key of ``SCENES``).

    Paper settings (section 4): Inception v3 from ImageNet weights (the notebook's "paper" head on the 1000
    logits, so the weight file with the top), 224x224, batch 64, Adam 1e-4 with exponential decay, motor
    MSE, lam and frame counts from Table 2; three training sessions of 100 epochs, early stopping with
    patience 20 only in the last, results from the weights after it (not the best-validation ones).
    """
    if key not in SCENES:
        raise ValueError(f"unknown scene {key!r}: expected one of {sorted(SCENES)}")
    scene = SCENES[key]
    config = default.get_config()
    config.dataset = scene.dataset
    config.lam = scene.lam
    config.beta = scene.beta
    config.max_train_frames = scene.train_frames
    config.max_test_frames = scene.test_frames
    config.training_sessions = PAPER_TRAINING_SESSIONS
    config.restore_best = False
    config.eval_checkpoint = "latest"
    # "Adam, learning rate 1e-4 with decay rate 0.99" (section 4.2; the decay interval is not given: once
    # an epoch, staircase, is our reading; the notebook decays by 0.9 every 10000 steps).
    config.optimizer.decay_rate = 0.99
    config.optimizer.decay_steps = 0
    config.optimizer.staircase = True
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
