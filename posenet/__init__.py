"""posenet: camera pose regression networks in Flax (the CGA-PoseNet paper and its baselines).

Modules (imported explicitly, so that ``import posenet`` stays light):

- :mod:`posenet.inception`: Inception v3, layer for layer ``keras.applications.InceptionV3``;
- :mod:`posenet.conv`: the CPU convolution policy (``conv_impl``) and convolution as matrix products;
- :mod:`posenet.pooling`: Inception's max and average pools as slices, with hand-written gradients;
- :mod:`posenet.weights`: Keras' ImageNet weight files (legacy HDF5) -> Flax variables, h5py only;
- :mod:`posenet.keras_layout`: Inception v3 as Keras layers, in the order Keras' weight files list them;
- :mod:`posenet.model`: ``PoseNet(backbone, head)`` with the "paper", "pooled" and "baseline" heads;
- :mod:`posenet.losses`: motor MSE (plain and sign-invariant), PoseNet's beta loss, learned homoscedastic,
  reprojection;
- :mod:`posenet.reprojection`: the reprojection loss (camera points, pinhole projection, clipped L1 pixels);
- :mod:`posenet.metrics`: standard and paper-compatible per-frame errors, the paper's point-cloud error, and
  their summaries;
- :mod:`posenet.train`: ``TrainState``, ``make_optimizer``, ``create_train_state``, ``train_step``,
  ``eval_step``;
- :mod:`posenet.host_memory`: an opt-in glibc malloc setting that saves XLA:CPU steps their page faults.

posenet imports :mod:`cga`, never ``datasets`` or ``experiments``.
"""
