"""posenet: camera pose regression networks in Flax (the CGA-PoseNet paper and its baselines).

Modules (imported explicitly, so that ``import posenet`` stays light):

- :mod:`posenet.inception`: Inception v3, layer for layer ``keras.applications.InceptionV3``, written
  against a typed ``ops`` protocol;
- :mod:`posenet.compute`: ``make_compute``, the one choice of convolution layers and dtypes;
- :mod:`posenet.cpu`: the XLA:CPU implementations (matrix-product convolutions, slice pools, Winograd,
  folded-BatchNorm inference kernels, host memory);
- :mod:`posenet.heads`: the pose heads (``PoseHead``) and the read-out of their outputs;
- :mod:`posenet.model`: ``PoseNet(backbone, head)``, ``build_posenet``, ``fast_init``;
- :mod:`posenet.forward`: a faster inference-only forward pass of a trained PoseNet;
- :mod:`posenet.weights`, :mod:`posenet.keras_layout`: Keras' ImageNet weight files -> Flax variables;
- :mod:`posenet.losses`, :mod:`posenet.reprojection`: the pose losses;
- :mod:`posenet.metrics`, :mod:`posenet.uncertainty`: per-frame errors, their summaries, uncertainties;
- :mod:`posenet.steps`: ``TrainState``, ``make_optimizer``, ``create_train_state``, ``train_step``,
  ``eval_step``.

posenet imports :mod:`cga`, never ``datasets`` or ``experiments``.
"""
