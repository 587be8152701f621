"""The implementations that make Inception v3 fast on XLA:CPU, apart from the architecture.

- :mod:`posenet.cpu.conv`: the ``conv_impl`` policy and convolution as matrix products (forward and
  backward);
- :mod:`posenet.cpu.pooling`: Inception's max and average pools as slices, with hand-written gradients;
- :mod:`posenet.cpu.winograd`: Winograd F(2x2, 3x3) and F(2, 7) convolutions (inference, float32);
- :mod:`posenet.cpu.folded`: the inference kernels: BatchNorm folded into the convolutions, and the
  choice among Eigen, Winograd, matrix-product and ``lax.conv`` kernels;
- :mod:`posenet.cpu.host_memory`: an opt-in glibc malloc setting that saves XLA:CPU steps their page
  faults.

The network picks among them in one place, :func:`posenet.compute.make_compute` (training) and
:func:`posenet.cpu.folded.make_plan` (inference). Measurements: docs/2026-12-cpu-performance.md.
"""
