"""Default hyperparameters for CGA-PoseNet (Pepe & Lasenby), every field commented.

Scene configs (``configs/kings.py`` ...) start from :func:`get_config` and change only what the paper
changes per scene (the dataset and ``lam``, paper Table 2). Any field can be overridden on the command
line, e.g. ``--config.batch_size=32 --config.optimizer.learning_rate=3e-4``; a field that is not here is an
error. This file is the only place a default is written: library code reads every field directly, and
``experiments.core.config_check`` validates a whole config at the start of every entry point.

Units: positions in metres, angles in degrees, learning rates per optimiser step.
"""

from __future__ import annotations

import ml_collections

# Where keras.applications keeps its downloaded legacy HDF5 weight files.
KERAS_TOP_WEIGHTS = "~/.keras/models/inception_v3_weights_tf_dim_ordering_tf_kernels.h5"
KERAS_NOTOP_WEIGHTS = "~/.keras/models/inception_v3_weights_tf_dim_ordering_tf_kernels_notop.h5"


def get_config() -> ml_collections.ConfigDict:
    """Returns the paper's training setup (section 4.2) on a placeholder dataset."""
    config = ml_collections.ConfigDict()

    # ---- run ----
    config.seed = 0  # Seeds parameter init, dropout, data shuffling and augmentation (one int for all).

    # ---- data ----
    config.dataset = "cambridge_landmarks/kings_college"  # TFDS name "<builder>/<config>".
    config.data_dir = ml_collections.config_dict.placeholder(str)  # TFDS data dir (None: TFDS default, ~/tensorflow_datasets or $TFDS_DATA_DIR).
    config.manual_dir = ml_collections.config_dict.placeholder(str)  # Folder holding manually downloaded zips/extracted scenes (None: TFDS default).
    config.lam = 200.0  # lam of the 1D-Up translator T_t = (lam + t e4)/sqrt(lam^2+|t|^2), metres (Table 2).
    config.image_size = 224  # Network input side S in pixels (the paper: 224x224).
    config.preprocessing = "inception"  # "inception": [-1, 1], random (train) / centre (eval) crop, what the
    #                                    ImageNet weights expect; "paper": the notebook's squash-resize to SxS
    #                                    and per-image min-max to [0, 1], no crop.
    config.channel_order = "rgb"  # Network input channels: "rgb", or "bgr" (the notebook's cv2.imread).
    config.color_jitter = 0.0  # Strength of training-time brightness/contrast/saturation jitter; 0.0 = off.
    config.position_normalization = "none"  # "none" | "center" | "center_scale": positions are encoded as
    #                                         (t - mean)/scale with training-set statistics before motors
    #                                         are built; the paper regresses raw positions ("none").
    config.max_train_frames = 0  # Subsample the training split to at most this many frames (evenly
    #                              spaced, after the cleaning policy); 0 = all.
    config.train_sequence_share = 1.0  # Train on this share of the training sequences (walks), drawn without
    #                                    replacement with config.seed after carving validation (round(share * S),
    #                                    at least 1 of S): an ensemble member of bagging by walk (docs/uncertainty.md).
    #                                    1.0 = every sequence.
    config.max_test_frames = 0  # The same for the test split (paper Table 2's test counts); 0 = all.
    config.validation_mode = "last_fraction"  # "last_fraction": the last `validation_fraction` of the
    #                                           training split (Keras validation_split, as the notebook);
    #                                           "sequences": the sequences in `validation_sequences`;
    #                                           "split": the dataset's own validation split (the synthetic
    #                                           courtyard's, 1.5.0: walks made like its test walks); the
    #                                           whole training split is trained on.
    config.validation_fraction = 0.2  # Share of the training split held out for validation/early stopping.
    config.validation_sequences = ()  # Sequence names held out when validation_mode == "sequences".
    config.batch_size = 64  # Global training batch (all devices, all hosts); must divide by device count.
    config.eval_batch_size = 64  # Global evaluation batch; the last partial batch is padded and masked.
    config.num_epochs = 100  # Training epochs over the (post-validation-split) training set.
    config.num_train_steps = -1  # Stop after this many steps; -1 = num_epochs * steps_per_epoch.
    config.keep_partial_batch = False  # Keep each epoch's last partial training batch (Keras' fit does:
    #                                    ceil(N/B) steps an epoch, one more compiled shape); False drops it
    #                                    (floor(N/B) steps, every batch full).
    config.training_sessions = 1  # Train this many sessions one after another (the paper: 3), each
    #                               num_epochs long, early stopping only in the last; results are the
    #                               weights after the last session (see experiments/training/loop.py).
    config.init_from_workdir = ""  # Start from the final weights of another run's directory (e.g. the
    #                                reprojection loss fine-tuned from a motor run, as Kendall and Cipolla
    #                                2017); "" = from config.model.pretrained_weights / random init.
    config.num_workers = 2  # grain worker processes for decoding/augmentation; 0 = in the main process.
    config.cache_train_images = False  # Keep each preprocessed training frame in memory after its first
    #                                    epoch (S*S*3*4 bytes per frame, per worker); needs a deterministic
    #                                    transform: preprocessing "paper" and color_jitter 0.0.

    # ---- model (read by posenet.create_train_state) ----
    config.model = ml_collections.ConfigDict()
    config.model.width = 1.0  # Inception v3 channel multiplier; 1.0 = Inception v3, 0.1-0.25 for CPU runs.
    config.model.head = "paper"  # "paper": Dense(2048, linear) -> Dense(8) on the 1000 logits (notebook);
    #                              "pooled": global average pool, dropout, Dense(8);
    #                              "baseline": pooled features, Dense(2048) + ReLU, then position (3) +
    #                              quaternion (4), PoseNet's head (Kendall 2015).
    config.model.outputs = "auto"  # The head's last layer: "motor" (Dense(8)), "pose" (Dense(3) + Dense(4))
    #                                or "auto", the head's own (paper, pooled: motor; baseline: pose). The
    #                                loss study trains one trunk with either ("baseline" + "motor").
    config.model.uncertainty = "none"  # "none" (the paper) or "motor_variance": a learned log-variance per
    #                                    motor coefficient beside the last layer, trained with the Gaussian
    #                                    NLL of the coefficients (needs a motor loss; docs/uncertainty.md).
    config.model.dropout = 0.0  # Dropout rate on the head's input features (every head; 0 = none, as the paper).
    config.model.dtype = "float32"  # Compute dtype: "float32" or "bfloat16" (parameters stay float32;
    # on CPU with conv_impl "matmul" only the convolutions' products take bfloat16 operands).
    config.model.conv_impl = "auto"  # Convolutions: "xla" (lax.conv), "matmul" (im2col matrix products,
    # forward and backward, faster on XLA:CPU at width >= 0.5 or in bfloat16) or "auto" (matmul on CPU
    # in bfloat16 or from width 0.5, xla otherwise; see posenet.cpu.conv.resolve_conv_impl).
    config.model.num_classes = 1000  # Logits of the backbone's top (the "paper" head sits on them).
    config.model.pretrained_weights = ""  # Keras legacy HDF5 ImageNet weights (KERAS_TOP_WEIGHTS for the
    #                                       "paper" head, KERAS_NOTOP_WEIGHTS otherwise); "" = random init.

    # ---- loss ----
    config.loss = "motor_mse"  # "motor_mse" (paper) | "motor_mse_sign_invariant" (min over +M, -M) |
    #                            "posenet_beta" (Kendall 2015) | "homoscedastic" (Kendall 2017) |
    #                            "reprojection" (Kendall 2017: mean clipped L1 pixel distance of the frame's
    #                            points projected with the predicted and the true pose; needs per-frame points).
    config.beta = 500.0  # Weight of the quaternion term of "posenet_beta".
    config.homoscedastic_init_s_t = 0.0  # Initial log-variance s_t of the position term ("homoscedastic").
    config.homoscedastic_init_s_q = -3.0  # Initial log-variance s_q of the rotation term ("homoscedastic").
    config.reprojection_clip_px = 1000.0  # "reprojection": each point's L1 pixel error is clipped here
    #                                       (about twice the stored frames' width: points far off the image
    #                                       do not dominate; clipped ones carry no gradient, so a clip
    #                                       below the starting model's errors stops all learning).
    config.reprojection_min_depth = 0.05  # "reprojection": points closer than this to the ground-truth
    #                                       camera are left out, predicted depths are clamped to it (units
    #                                       of the target space: metres when position_normalization="none").
    config.variance_beta = 1.0  # With config.model.uncertainty = "motor_variance": the beta of beta-NLL
    #                             (posenet.losses.motor_variance_nll). 1: the motor is trained by the motor
    #                             MSE's gradient and the variance by the NLL; 0: the plain NLL, which left the
    #                             courtyard's positions unlearned (8.25 m, docs/uncertainty.md).

    # ---- optimiser: Adam with optax.exponential_decay ----
    config.optimizer = ml_collections.ConfigDict()
    config.optimizer.learning_rate = 1e-4  # Initial learning rate (paper 4.2).
    config.optimizer.decay_steps = 10000  # Transition steps of the decay; 0 = one epoch (steps_per_epoch).
    config.optimizer.decay_rate = 0.9  # lr = lr0 * rate^(step/decay_steps). Notebook: 0.9 every 10000
    #                                    steps, staircase. Paper text "decay rate 0.99": decay_rate=0.99,
    #                                    decay_steps=0 (per epoch), staircase=True.
    config.optimizer.staircase = True  # Integer (staircase) exponent instead of a smooth decay.
    config.optimizer.floor_rate = 0.0  # The rate never falls below this fraction of learning_rate; 0 = no
    #                                    floor (the study: decay to 0.1 at 75 % of the steps, then hold).
    config.optimizer.grad_clip_norm = 0.0  # Clip gradients to this global norm; 0.0 = off.
    config.optimizer.adam_epsilon = 1e-7  # Adam's epsilon (Keras' default, the authors' optimiser).
    config.optimizer.weight_decay = 0.0  # Decoupled weight decay (AdamW) on kernels, per unit of the
    #                                      learning rate; 0.0 = off (the paper: plain Adam).
    config.optimizer.ema_decay = 0.0  # Exponential moving average of the parameters, decay per step (e.g.
    #                                   0.995); validation, checkpoints' evaluation and test use the average.
    #                                   0.0 = off (the paper). Warm-up: min(decay, (1+step)/(10+step)).

    # ---- early stopping, checkpoints, logging ----
    config.early_stopping_patience = 20  # Stop after this many evaluations (epochs) without a lower val loss.
    config.restore_best = True  # At the end, return (and evaluate by default) the best-validation weights.
    config.checkpoint_keep = 3  # Latest checkpoints kept (the best-validation one is kept separately).
    config.checkpoint_every_steps = 0  # Checkpoint every this many steps (and after each validation and
    #                                    the last step); 0 = at every epoch end.
    config.log_every_steps = 50  # Fetch metrics to the host and write them every this many steps.
    config.eval_every_epochs = 1  # Validate (and checkpoint) every this many epochs; 0 = no validation
    #                               (no early stopping, no best checkpoint: evaluation uses the latest).
    config.monitor_train_frames = 0  # At every validation also measure the median errors on this many
    #                                  evenly spaced training frames (evaluation transform; "train_*" keys
    #                                  of validation_curve.jsonl): is a fine-tune fitting its training
    #                                  frames while validation gets worse? 0 = off.
    config.progress_bar = True  # tqdm bar with step, epoch, loss, images/s and ETA (process 0 only).

    # ---- evaluation ----
    config.eval_checkpoint = "best"  # Default checkpoint for experiments.evaluate: "best" | "latest" | STEP.
    config.paper_decode_with_gt_norm = True  # Paper-compatible metrics decode the predicted point with the
    #                                          ground-truth |x|^2, as the authors' notebook does (this is
    #                                          what the paper's numbers used); False: exact decoding.
    config.figure_rotor_convention = "cga"  # Rotors drawn in Figure 4 (rotor scatter): "cga" (ours) or
    #                                         "notebook" (the notebook's map w + x e13 + y e23 + z e12).

    # ---- calibration of the uncertainty sigmas (experiments.inference.calibration) ----
    config.calibration = ml_collections.ConfigDict()
    config.calibration.levels = (0.68, 0.95)  # Coverage levels alpha of the split-conformal bounds: a frame's
    #                                           bound scale_alpha * sigma holds its error with probability
    #                                           >= alpha; 0.68 / 0.95 as the 1 / 2 sigma of a Gaussian.
    config.calibration.distance_warning_ratio = 1.5  # evaluate warns when the evaluated frames' median distance
    #                                                  to the nearest training camera exceeds the validation
    #                                                  frames' by this factor: the bounds then tend to hold
    #                                                  too few (docs/uncertainty.md).

    # ---- refinement on a map of the training images (experiments.refinement, docs/refinement.md) ----
    config.refinement = ml_collections.ConfigDict()
    config.refinement.max_features = 8192  # SIFT features per frame at most (COLMAP's default).
    config.refinement.map_neighbours = 10  # Map frames each map frame is matched with (nearest by pose).
    config.refinement.ratio = 0.8  # Lowe's ratio test of a descriptor match (mutual nearest neighbours).
    config.refinement.max_epipolar_px = 2.0  # A map match is kept when its Sampson distance to the epipolar
    #                                         geometry of the two known poses is below this (pixels).
    config.refinement.min_pair_matches = 12  # A map pair with fewer kept matches is dropped.
    config.refinement.min_triangulation_deg = 1.5  # A map point needs rays at least this far apart (COLMAP's
    #                                                triangulator default).
    config.refinement.max_reprojection_px = 4.0  # ... and must reproject within this in every frame (COLMAP's).
    config.refinement.view_depth_m = 0.0  # Depth (m) along the optical axes in the pose distance that picks
    #                                       frames seeing one place; 0 = the median depth of the training
    #                                       frames' stored points (else a quarter of the training extent).
    config.refinement.frames = 16  # Map frames a query is matched with, nearest to its prior (--refine_frames;
    #                                chosen on the courtyard's validation walks, docs/refinement.md).
    config.refinement.min_inliers = 30  # Fewer PnP inliers than this keeps the prior (--refine_min_inliers).
    config.refinement.ransac_max_error_px = 4.0  # PnP RANSAC inlier threshold (pixels).
    config.refinement.max_shift_fraction = 0.5  # A refined centre farther than this share of the training
    #                                             positions' extent (bounding-box diagonal) from the prior
    #                                             keeps the prior.
    config.refinement.max_turn_deg = 45.0  # A refined rotation farther than this from the prior keeps it.

    # ---- lambda analysis (experiments.lambda_analysis) ----
    config.lambda_analysis = ml_collections.ConfigDict()
    config.lambda_analysis.lams = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0)  # Grid (m).
    config.lambda_analysis.depths = (10.0, 30.0)  # Distances (m) of points in front of the camera.
    config.lambda_analysis.forward_axis = 2  # Camera-frame axis looking forward (2 = +z, as OpenCV/SfM).
    config.lambda_analysis.tolerance = 0.05  # Recommended lam: smallest grid lam whose median distortion at
    #                                          the largest depth is <= tolerance * depth.

    # ---- compilation (speed of short runs; results unchanged) ----
    config.compilation_cache_dir = ""  # Persistent XLA compilation cache dir; "" = off.
    config.disable_most_optimizations = False  # jax_disable_most_optimizations (faster compile, slower run).
    config.keep_freed_host_memory = False  # posenet.cpu.host_memory.keep_freed_memory(): glibc keeps freed
    #                                        memory instead of page-faulting it in again: faster width-1.0
    #                                        XLA:CPU steps, slower narrow ones; the process keeps its peak
    #                                        heap (docs/2026-12-cpu-performance.md). Results unchanged.
    return config
