"""CPU demo: CGA-PoseNet on the rendered ``synthetic_scene/courtyard`` (no download, random init).

A narrow Inception v3 (width 0.25) on the whole frame squashed to 139x139, so that training finishes in
minutes on 2 CPU cores; the loss (motor MSE), the motor labels and the evaluation are the paper's. Used by
``make demo`` (``python -m experiments.demo``).

Validation: the last frames of the canonically ordered training split are the end of a walk on the
outermost lane, which measures extrapolation more than interpolation and bottoms out early; the demo
therefore evaluates the last checkpoint (``eval_checkpoint = "latest"``) of a parameter average
(``optimizer.ema_decay``), keeps validation for monitoring only (``early_stopping_patience`` larger than
the run) and holds out just 2 % (30 frames). How each setting was chosen, with the measurements:
``docs/2026-12-demo-tuning.md``.
"""

from configs import default


def get_config():
    """Returns the demo config."""
    config = default.get_config()
    config.dataset = "synthetic_scene/courtyard"
    config.lam = 10.0
    config.position_normalization = "center"
    config.image_size = 139
    config.preprocessing = "paper"  # the whole frame squashed (a 139x139 crop of 455x256 sees too little)
    config.batch_size = 16
    config.eval_batch_size = 64
    config.num_epochs = 24  # 2184 steps (1470 frames / 16 = 91 per epoch)
    config.num_workers = 1
    config.cache_train_images = True  # decode + squash each frame once (348 MB); batches unchanged
    config.validation_fraction = 0.02
    config.model.width = 0.25
    config.model.head = "pooled"
    config.model.dropout = 0.0
    config.model.pretrained_weights = ""
    config.loss = "motor_mse"
    config.optimizer.learning_rate = 2e-3
    config.optimizer.decay_steps = 0  # per epoch
    config.optimizer.decay_rate = 0.9259  # 0.95 ** 1.5 per epoch: 0.16 of the start after 24 epochs
    config.optimizer.staircase = False
    config.optimizer.ema_decay = 0.995  # evaluate the moving average of the parameters (about 200 steps)
    config.early_stopping_patience = 1000
    config.eval_checkpoint = "latest"
    config.log_every_steps = 20
    config.checkpoint_keep = 2
    return config
