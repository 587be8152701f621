"""The loss study (``python -m experiments.study --study=configs/studies/losses.py --workdir=DIR``).

Motor MSE against PoseNet's weighted losses, the reprojection loss and retrieval, on both synthetic scenes,
the same network, input, steps and schedule for every method, three seeds each. Every run is an ordinary
``experiments.train`` run (``DIR/<name>/seed_<k>``); ``experiments.study_lib`` runs and collects them.

Entries of ``runs`` (made in the order of ``order``: candidates before the selection, the start of a
fine-tune before it), each a ConfigDict:
  ``scene``, ``method`` (the row of the table), ``config`` (a whole run config), ``seeds``;
  ``lam_factor``: the run's lam is this times the lam ``experiments.lambda_analysis`` recommends for the
  scene (computed once per scene on the training poses, ``DIR/lambda/<scene>``);
  ``init_from``: the entry whose run of the same seed this one starts from (``config.init_from_workdir``);
  ``select_from`` + ``select_field``: candidates (entries run before) evaluated on the validation split,
  the best one's ``config.<select_field>`` is used (never the test split);
  ``retrieval``: also report retrieval (k nearest training frames in this run's feature space) and the
  nearest-training-pose oracle.

Sizing (2-core CPU): a width-0.1 Inception v3 on 99x99 squashed frames, batch 16, ``STEPS`` steps, EMA
evaluation of the last weights. Measured: 0.108 s a step, and about 22 s for the evaluation with retrieval,
so about 2 minutes 10 s a run; 40 runs, about 80 minutes (2026-12-15).
"""

import ml_collections

from configs import synthetic

# TFDS name and the depths (m) of lambda_analysis' distortion points: a camera in the 6.4 x 5.6 m room
# sees surfaces 1-5 m away, in the courtyard 10-30 m.
SCENES = {"courtyard": ("synthetic_scene/courtyard", (10.0, 30.0)), "room": ("synthetic_scene/room", (1.5, 4.0))}
SEEDS = (0, 1, 2)
STEPS = 1000  # training steps of every run (the reprojection fine-tune: REPROJECTION_STEPS more)
REPROJECTION_STEPS = 300
LAM_SWEEP = (0.1, 3.0)  # factors of the scene's lam, one seed each
BETAS = (100.0, 300.0, 1000.0)  # posenet_beta candidates, inside PoseNet's ranges (120-750 indoor, 250-2000 outdoor)
RETRIEVAL_K = (1, 5)


def base(dataset: str, depths) -> ml_collections.ConfigDict:
    """The common run config: the demo's recipe, smaller and shorter (lam set by the runner)."""
    config = synthetic.get_config()
    config.dataset = dataset
    config.lambda_analysis.depths = depths
    config.image_size = 99
    config.model.width = 0.1
    config.num_train_steps = STEPS
    config.num_epochs = 100  # long enough for STEPS steps (the stream is cut at num_train_steps)
    config.optimizer.decay_steps = STEPS  # smooth decay to 0.16 of the start at the end, as the demo
    config.optimizer.decay_rate = 0.16
    config.optimizer.staircase = False
    config.optimizer.ema_decay = 0.99
    config.eval_every_epochs = 0  # no validation during training: every run evaluates its last weights
    config.validation_fraction = 0.1
    config.checkpoint_every_steps = 200
    config.progress_bar = False
    config.log_every_steps = 100
    return config


def _entry(scene, method, config, seeds=SEEDS, **extra) -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict(dict(scene=scene, method=method, config=config, seeds=seeds,
                                          lam_factor=extra.get("lam_factor", 1.0),
                                          init_from=extra.get("init_from", ""),
                                          select_from=extra.get("select_from", ()),
                                          select_field=extra.get("select_field", ""),
                                          retrieval=extra.get("retrieval", ())))


def get_config() -> ml_collections.ConfigDict:
    study = ml_collections.ConfigDict()
    study.reference = "motor_mse"  # the method every other one is compared with
    runs = {}
    for scene, (dataset, depths) in SCENES.items():
        motor = base(dataset, depths)
        runs[f"{scene}-motor_mse"] = _entry(scene, "motor_mse", motor, retrieval=RETRIEVAL_K)
        for factor in LAM_SWEEP:
            runs[f"{scene}-motor_mse-lam_x{factor:g}".replace(".", "_")] = _entry(scene, f"motor_mse, lam x {factor:g}",
                                                                 base(dataset, depths), seeds=SEEDS[:1],
                                                                 lam_factor=factor)
        sign = base(dataset, depths)
        sign.loss = "motor_mse_sign_invariant"
        runs[f"{scene}-sign_invariant"] = _entry(scene, "motor_mse_sign_invariant", sign)
        candidates = []
        for beta in BETAS:
            c = base(dataset, depths)
            c.update(loss="posenet_beta", beta=beta)
            c.model.head = "baseline"
            candidates.append(f"{scene}-posenet_beta-b{beta:g}")
            runs[candidates[-1]] = _entry(scene, f"posenet_beta, beta {beta:g} (candidate)", c, seeds=SEEDS[:1])
        chosen = base(dataset, depths)
        chosen.loss = "posenet_beta"
        chosen.model.head = "baseline"
        runs[f"{scene}-posenet_beta"] = _entry(scene, "posenet_beta", chosen, select_from=tuple(candidates),
                                               select_field="beta")
        homo = base(dataset, depths)
        homo.loss = "homoscedastic"
        homo.model.head = "baseline"
        runs[f"{scene}-homoscedastic"] = _entry(scene, "homoscedastic", homo)
        reproj = base(dataset, depths)
        reproj.loss = "reprojection"
        reproj.num_train_steps = REPROJECTION_STEPS
        reproj.optimizer.decay_steps = REPROJECTION_STEPS
        reproj.optimizer.learning_rate = motor.optimizer.learning_rate / 20  # a fine-tune: 1e-4
        runs[f"{scene}-reprojection"] = _entry(scene, "reprojection (from motor_mse)", reproj,
                                               init_from=f"{scene}-motor_mse")
    study.runs = runs
    study.order = tuple(runs)  # ConfigDict sorts its keys: this is the order the runs are made in
    return study
