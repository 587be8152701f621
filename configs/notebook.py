"""The authors' notebook recipe, step by step: ``--config=configs/notebook.py:<scene>`` (a key of
``configs/scenes.SCENES``; default kings).

``configs/<scene>.py`` follows the paper's text; this follows the Keras/Colab notebook that produced the
published numbers (facts: ``../shared/reference/facts.md`` section 2). What differs from the paper configs:

- input: ``cv2.imread`` order, BGR (``channel_order="bgr"``); the frame squashed to 224x224, aspect not
  kept, no crop, per-image min-max to [0, 1] (``preprocessing="paper"``). The notebook squashes the
  original 1920x1080 (Cambridge) or 640x480 (7-Scenes) file; we squash the stored frame (short side 256,
  JPEG quality 95), the same geometry from a smaller source (differences are of resampling only);
- learning rate: ``ExponentialDecay(1e-4, 10000, 0.9, staircase=True)`` (the paper's text says 0.99);
- early stopping: ``EarlyStopping(val_loss, patience=20)`` for Cambridge and 10 for 7-Scenes, best weights
  not restored: the results are the last weights (``restore_best=False``, ``eval_checkpoint="latest"``);
- Keras' ``fit`` keeps the last partial batch of every epoch (``keep_partial_batch=True``): Shop Façade's
  185 training frames are 3 steps an epoch, not 2;
- the rotors of Figure 4 are drawn in the notebook's quaternion -> rotor map ``w + x e13 + y e23 + z e12``
  (``figure_rotor_convention="notebook"``);
- the paper-compatible metrics decode the predicted point with the ground truth's ``|x|^2``
  (``paper_decode_with_gt_norm=True``, as everywhere by default).

Shared with the paper configs: three training sessions with early stopping in the last
(``training_sessions=3``), Table 2's frame counts, batch 64, 100 epochs a session, ``validation_split=0.2``
(the last 20 % of the training frames), the "paper" head on the ImageNet Inception v3 with its top, motor
MSE, lam. Not reproduced: the notebook's 7-Scenes loader reads sequences 10-14 as ``seq-01`` (a
one-character parse); ours reads the official splits.
"""

from configs import scenes


def get_config(scene: str = "kings"):
    """Returns the notebook's recipe for ``scene``."""
    scene = scene or "kings"
    config = scenes.scene_config(scene)
    config.channel_order = "bgr"
    config.preprocessing = "paper"
    config.optimizer.decay_rate = 0.9
    config.optimizer.decay_steps = 10000
    config.optimizer.staircase = True
    config.early_stopping_patience = scenes.NOTEBOOK_PATIENCE[scenes.SCENES[scene].indoor]
    config.restore_best = False
    config.eval_checkpoint = "latest"
    config.keep_partial_batch = True
    config.figure_rotor_convention = "notebook"
    config.paper_decode_with_gt_norm = True
    return config
