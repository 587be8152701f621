"""The loss study (``python -m experiments.study --study=configs/studies/losses.py --workdir=DIR --scenes=S``).

Does the paper's plain motor MSE do as well as PoseNet's weighted losses? Every method trains the same
network (``MODEL``: one trunk, only the last layer's output count differs: 8 motor coefficients, or 3 + 4),
on the same data, input, budget and schedule; each is tuned with the same number of trials, on a
validation split of whole training walks (never on test), then trained again with ``SEEDS``, seeds not
used in tuning. ``experiments.studies.losses.runner`` runs it; ``docs/study.md`` is the write-up.

The protocol of the third pass (written 2026-12-23, before its runs; ``docs/study.md`` states it in
words; a change after a result is seen is a new, dated, disclosed round):

- Grids, fixed in advance, no adaptive growth: every method trained from scratch, learning rates
  ``LEARNING_RATES`` x three values of its own hyperparameter (``methods()``), 9 trials each at ``STEPS``
  steps with ``TUNING_SEED``; the fine-tune, 5 rates. Selection: the lowest validation score
  (``experiments.studies.losses.runner.validation_score``); a selection on an edge of its grid is reported
  (``selected_interior`` false), not chased.
- Budgets: final runs ``COURTYARD_FINAL_STEPS`` (courtyard) and ``FINAL_STEPS`` (room), the fine-tune
  ``FINE_TUNE_STEPS``; no further budget rounds. Convergence (``CONVERGENCE``), position and rotation
  alike, on the seed-averaged validation curve: the last quarter improves its best value before it by less
  than ``flat_tolerance``; a fine-tune is judged on its own curve, its start's stated beside it.
- Seeds ``SEEDS`` (0-4) for the final runs.
- Statistics (``STATISTICS``): the difference of seed-averaged test medians; a hierarchical bootstrap
  resampling seeds, then blocks of ``block_length`` consecutive test frames within each walk; its 95 %
  interval and two-sided p. The block length of each scene (``SCENES[...]["block_length"]``) is the
  largest Politis-White estimate over the validation walks' per-frame errors, both metrics, of the
  previous round's selected trials (``BLOCK_LENGTH_FROM``), rounded up
  (``experiments.studies.statistics.block_length``; never test errors).
- Decision rule: the primary family (``PRIMARY``: motor_mse against posenet_beta and homoscedastic, in
  position and rotation, 4 per scene) and the secondary family (retrieval against each regressor in its
  own features, and the fine-tune's change to its start) are Holm-corrected per scene, each on its own;
  a difference is called when its Holm-adjusted p is below ``alpha``. The paired t-test over the seeds'
  median differences is reported beside it and decides nothing. A difference not called is "no
  difference detected"; no equivalence is claimed (no margin was set).

Fields of ``get_config()`` (a ConfigDict):
  ``scenes``: name -> ``dataset`` (TFDS), ``depths`` (lambda_analysis' distortion depths, m),
    ``validation_sequences`` (the held-out walks), ``validation_rule`` (how they were chosen, words),
    ``final_steps`` (the final runs' steps for every method trained from scratch; 0: its ``steps``) and
    ``block_length`` (test frames per bootstrap block);
  ``base``: the run config every trial and final run starts from;
  ``methods``: name -> ``loss``, ``outputs`` (``config.model.outputs``), ``grid`` (own hyperparameter:
    a run-config field, or ``lam_factor`` / ``beta_factor``, times the scene's recommended lam / balanced
    beta, with its values),
    ``learning_rates`` (crossed with ``grid``), ``init_from`` (a method whose selected trial / final run
    of the same seed this one fine-tunes), ``steps`` (its training steps), ``monitor_train_frames``
    (``config.monitor_train_frames``: training frames also measured at each validation),
    ``eval_every_epochs`` (how often its curve is measured);
  ``order``: the methods in the order they run (a fine-tune after the method it starts from);
  ``decay_fraction``: each run's rate decays over this share of its steps, then holds at its floor;
  ``tuning_seed``, ``seeds``; ``retrieval_k``; ``statistics`` (bootstrap samples, its seed, alpha);
  ``primary``: the primary family's ``(a, b)`` pairs; ``convergence`` (``flat_tolerance``,
  ``target_ratio``); ``block_length_from``: ``(method, ((field, value), ...))`` pairs, the trials whose
  validation errors fix the block length.

Compute (2-core CPU, measured 2026-12-18): see ``docs/study.md``. For a GPU and a real scene:
``get_config("kings")`` (``configs/studies/losses.py:kings``) keeps every rule and scales the network up.
"""

import ml_collections

from configs import synthetic

STEPS = 2000  # training steps of every tuning trial trained from scratch
FINAL_STEPS = 4000  # and of every final run trained from scratch: at 2000 steps two of the courtyard's
#                     final validation curves still fell (motor_mse 5.4 %, posenet_beta 7.9 % in the last
#                     quarter, against the 5 % rule; docs/study.md), so the final budget was doubled for all
COURTYARD_FINAL_STEPS = 6000  # the courtyard's: at 4000 steps posenet_beta's seed-averaged curve still
#                               dipped 10.8 % in the last quarter (docs/study.md), so the courtyard's final
#                               budget was raised for every method alike; the room was flat at FINAL_STEPS
DECAY_FRACTION = 0.75  # the rate falls smoothly to FLOOR_RATE of its start over this share of a run's
#                        steps and holds there, so the last quarter asks whether more steps would help
FLOOR_RATE = 0.1
FINE_TUNE_STEPS = 400  # the reprojection fine-tune's steps, after its start's STEPS
MONITOR_TRAIN_FRAMES = 300  # the fine-tune also measures its training frames at every validation
EVAL_EVERY_EPOCHS = 2  # validation (the curves) every this many epochs
LEARNING_RATES = (1e-3, 3e-3, 1e-2)  # shared by every method trained from scratch (Adam's first rate); 1e-2
#                                     added in the third pass: 3e-3, the top, was selected everywhere
TUNING_SEED = 100  # the seed of every tuning trial; the final runs use SEEDS
SEEDS = (0, 1, 2, 3, 4)  # five since the third pass (three before)
CONVERGENCE = dict(flat_tolerance=0.05,  # the last quarter may improve the best value before it by less
                   target_ratio=3.0)  # and the validation median position is this many times the mean pose's
STATISTICS = dict(bootstrap_samples=10_000, bootstrap_seed=0, alpha=0.05)
PRIMARY = (("motor_mse", "posenet_beta"), ("motor_mse", "homoscedastic"))  # the primary family's pairs
# The block length comes from the validation errors of the second pass's selected trials (tuning seed):
BLOCK_LENGTH_FROM = {"motor_mse": {"optimizer.learning_rate": 3e-3, "lam_factor": 0.1},
                     "posenet_beta": {"optimizer.learning_rate": 3e-3, "beta_factor": 1.0},
                     "homoscedastic": {"optimizer.learning_rate": 3e-3, "homoscedastic_init_s_q": 0.0}}
BLOCK_LENGTHS = {"courtyard": 9, "room": 14}  # frames per block: the rule on BLOCK_LENGTH_FROM's validation
#                                              errors (docs/study/runs/<scene>/block_length.json), 2026-12-23

# Validation: whole training walks from inside the covered area. Rule: for each test lane, the training
# lane just inside it is held out in one direction only (its reverse walk stays in training), the
# directions alternating; never the innermost or outermost lane. Why one direction: a test frame lies
# between two training lanes walked both ways, so its nearest training views are 0.2-0.6 m away in both
# directions; a held-out walk keeps its reverse walk (same places, looking the other way) and has the
# neighbouring lanes 0.4-0.6 m away each way, as test does. Holding out both directions would leave a
# gap of two lane spacings with no training view at all (extrapolation again, as the last-10 % split).
# Measured afterwards (2026-12-24): the kept reverse walk puts these walks 0.07 m from the nearest training
# camera (median) against 0.27 m for the test walks (room 0.034 against 0.094 m): the same walks for every
# method, so the comparison stands, but too close to calibrate uncertainty on. synthetic_scene 1.5.0 adds a
# courtyard validation split made like the test walks (validation_mode "split", docs/uncertainty.md); the
# third pass ran on 1.4.0 with these walks and is left as it ran.
SCENES = {
    "courtyard": dict(dataset="synthetic_scene/courtyard", depths=(10.0, 30.0),
                      final_steps=COURTYARD_FINAL_STEPS, block_length=BLOCK_LENGTHS["courtyard"],
                      # lanes 1/9, 4/9, 7/9 (clockwise, anticlockwise, clockwise)
                      validation_sequences=("train_01", "train_04", "train_07")),
    "room": dict(dataset="synthetic_scene/room", depths=(1.5, 4.0), final_steps=FINAL_STEPS,
                 block_length=BLOCK_LENGTHS["room"],
                 # lane 1/3 (train_01): inside the test lanes 1/2 and 1/6 is only the innermost lane
                 validation_sequences=("train_01",)),
}
VALIDATION_RULE = ("one direction of the training lane just inside each test lane (not the innermost or "
                   "outermost lane), its reverse walk kept in training; the same walks for every method")

# The one network: Inception v3 at width 0.25 on the whole frame squashed to 99x99, then PoseNet's trunk
# (pooled features, Dense(2048) + ReLU); only the last layer differs (model.outputs).
MODEL = dict(width=0.25, head="baseline", dropout=0.0)
IMAGE_SIZE = 99


def base(steps: int = STEPS) -> ml_collections.ConfigDict:
    """The run config every trial and final run starts from (dataset, lam and the method set later)."""
    config = synthetic.get_config()
    config.image_size = IMAGE_SIZE
    config.model.update(MODEL)
    config.num_train_steps = steps
    config.num_epochs = 1000  # longer than any run (the stream is cut at num_train_steps)
    config.validation_mode = "sequences"
    config.optimizer.decay_steps = round(DECAY_FRACTION * steps)  # smooth decay to FLOOR_RATE, then held
    config.optimizer.decay_rate = FLOOR_RATE
    config.optimizer.floor_rate = FLOOR_RATE
    config.optimizer.staircase = False
    config.optimizer.ema_decay = 0.99  # evaluated: the parameter average of the last step
    config.eval_every_epochs = EVAL_EVERY_EPOCHS
    config.early_stopping_patience = 10_000  # no early stopping: every run trains its whole budget
    config.restore_best = False
    config.eval_checkpoint = "latest"
    config.checkpoint_keep = 1
    config.checkpoint_every_steps = 400
    config.progress_bar = False
    config.log_every_steps = 100
    return config


def _method(loss, outputs, grid, learning_rates=LEARNING_RATES, init_from="", steps=STEPS, monitor_train_frames=0,
            eval_every_epochs=EVAL_EVERY_EPOCHS):
    name, values = grid
    return dict(loss=loss, outputs=outputs, grid=dict(field=name, choices=tuple(values)),
                learning_rates=tuple(learning_rates), init_from=init_from, steps=steps,
                monitor_train_frames=monitor_train_frames, eval_every_epochs=eval_every_epochs)


def methods() -> dict:
    """Each method's loss, last layer and tuning grid (learning rates x its own hyperparameter)."""
    return {
        # lam: the scene's lambda_analysis value (x1), 10x below it, and (third pass) 0.03, past the edge x0.1
        "motor_mse": _method("motor_mse", "motor", ("lam_factor", (0.03, 0.1, 1.0))),
        # beta: the scene's balanced beta (the mean pose's two terms equal, grid.balanced_beta), 10x
        # above it (rotations fall further than positions while training), and (third pass) 0.3, past the
        # edge x1. PoseNet's published ranges (250 and 1000) left positions at the mean pose on the
        # courtyard: withdrawn and not counted, docs/study.md.
        "posenet_beta": _method("posenet_beta", "pose", ("beta_factor", (0.3, 1.0, 10.0))),
        # initial s_q: Kendall and Cipolla's -3, 0, and (third pass) +3, past the edge 0
        "homoscedastic": _method("homoscedastic", "pose", ("homoscedastic_init_s_q", (-3.0, 0.0, 3.0))),
        # Kendall and Cipolla's fine-tune from the learned-weights model; its own hyperparameter is the rate
        # (3e-6 added in the third pass, below the edge 1e-5)
        "reprojection": _method("reprojection", "pose",
                                ("optimizer.learning_rate", (3e-6, 1e-5, 3e-5, 1e-4, 3e-4)),
                                learning_rates=(), init_from="homoscedastic", steps=FINE_TUNE_STEPS,
                                monitor_train_frames=MONITOR_TRAIN_FRAMES, eval_every_epochs=1),
    }


def get_config(arg: str = "") -> ml_collections.ConfigDict:
    """The study on the two synthetic scenes; ``"kings"``: the same study on Cambridge's King's College
    at the paper's size (width 1.0, 224 px, ImageNet weights) for a GPU (see docs/study.md)."""
    study = ml_collections.ConfigDict()
    study.scenes = {name: dict(scene, validation_rule=VALIDATION_RULE) for name, scene in SCENES.items()}
    study.base = base()
    study.methods = methods()
    study.order = ("motor_mse", "posenet_beta", "homoscedastic", "reprojection")
    study.reference = "motor_mse"
    study.decay_fraction = DECAY_FRACTION
    study.tuning_seed = TUNING_SEED
    study.seeds = SEEDS
    study.retrieval_k = (1, 5)
    study.statistics = dict(STATISTICS)
    study.primary = PRIMARY
    study.convergence = dict(CONVERGENCE)
    study.block_length_from = tuple((method, tuple(settings.items())) for method, settings in BLOCK_LENGTH_FROM.items())
    if arg == "kings":
        _kings(study)
    elif arg:
        raise ValueError(f"configs/studies/losses.py: unknown variant {arg!r} (expected '' or 'kings')")
    return study


def _kings(study: ml_collections.ConfigDict) -> None:
    """King's College at the paper's network size, the rules and grids unchanged. Validation: training
    sequence 4 (the training sequences are 1, 4, 5, 6, 8; test 2, 3, 7), a whole walk; check its share and
    place (the runner logs both) before trusting it, since the synthetic rule needs lanes."""
    study.scenes = {"kings": dict(dataset="cambridge_landmarks/kings_college", depths=(10.0, 50.0),
                                  validation_sequences=("seq4",), final_steps=0, block_length=0,
                                  validation_rule="one whole training sequence (seq4), its frames never in training")}
    config = study.base
    config.image_size = 224
    config.preprocessing = "inception"
    config.model.width = 1.0
    config.model.pretrained_weights = "imagenet"
    config.batch_size = 32
    config.num_train_steps = 30_000
    config.optimizer.decay_steps = 30_000
    config.cache_train_images = False
    config.num_workers = 8
    config.checkpoint_every_steps = 2000
    for method in study.methods.values():
        method.steps = 30_000 if not method.init_from else 5_000
    # block_length 0: fix it from the validation errors (``--block_length``) before the final runs
