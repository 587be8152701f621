"""Training throughput: our Flax CGA-PoseNet against the authors' Keras model, same machine, same run.

Both sides train the paper's network (Inception v3 from scratch, weights=None; head on the 1000 logits:
Dense(2048) -> Dense(8); MSE on the 8 motor coefficients; Adam with the notebook's exponential decay) on
the same random batch (``--batch`` images of ``--resolution`` squared). After warm-up (compilation) the two
are timed in interleaved rounds (``--rounds`` x ``--steps`` steps each) so that load from other processes
hits both alike; the per-side figure is the median over rounds of images per second. The Keras side
runs in a process of its own (spawned: a fresh interpreter, TensorFlow's threads only, the C library's
default malloc settings), driven round by round over a pipe; ours applies
:func:`posenet.host_memory.keep_freed_memory` first (``--no-keep-freed-memory`` to leave malloc alone;
``experiments.train`` applies it with ``config.keep_freed_host_memory``, off by default).

The Keras side is the notebook's model compiled with Keras' defaults (a ``tf.function`` graph, oneDNN
kernels). The notebook itself compiled with ``run_eagerly=True``, which is slower still; we compare with
the faster setting.

XLA:CPU options (see ``--xla-preset``) must be set before JAX starts, so they are applied at import time
from the command line. Last line of output: one JSON object
``{"flax_images_per_s", "keras_images_per_s", "ratio", "batch", "resolution", "device", ...}``.

Run: ``python -m benchmarks.train_step [--batch 8] [--resolution 224] [--dtype float32]``.

Findings on the 2-core AVX-512 (AVX512-BF16) CPU this was written on. Every figure is a same-run
ratio or a same-session time, since absolute times moved 2-3x with the load from other jobs.

- ``lax.conv`` (``--conv-impl xla``; jaxlib 0.10.2: thunk runtime, YNNPACK for convolutions, dots and
  reductions): 1.7-1.95 s per batch-8 step at 224x224, ratio 0.51-0.71. A profile
  (``--xla_cpu_enable_xprof_traceme``) puts ~75 % of the step in convolution kernels, and per
  convolution they reach only 15-50 GFLOP/s on the stem (3x3 with 32-80 input channels) and on most
  backward-filter convolutions (including the 1x1 ones), against ~150 GFLOP/s for a float32 matrix
  product of the same size (the same for XLA and TensorFlow) and ~280 GFLOP/s with bfloat16 operands
  accumulated in float32. The step computes 146.5 GFLOP of convolutions.
- XLA flag sets (``--xla-preset``): none helped (``ynn_conv_dot`` 0.31, ``no_ynn`` 0.41; ``onednn``,
  ``xnnpack`` slower); bfloat16 through ``lax.conv`` is slower still: XLA:CPU upcasts bfloat16
  convolutions, dots without a float32 result type, and elementwise ops to float32 with converts.
- Pooling as strided slices with a custom max-pool gradient (no argmax reduce-window): ~5 %.
- Convolutions as matrix products (``posenet.conv``: im2col, and a custom VJP whose filter and input
  gradients are matrix products too; ``--conv-impl matmul``, the CPU default ``auto`` at width 1):
  1.39-1.75 s per step in float32, 1.00-1.25 s with ``--dtype bfloat16`` (mixed precision: bfloat16
  operands, float32 accumulation, float32 BatchNorm). Final same-run ratios (4 interleaved rounds):
  float32 vs Keras float32 **0.65** (Keras 1.05-1.16 s); bfloat16 vs Keras float32 0.94; bfloat16 vs
  Keras ``--keras-policy mixed_bfloat16`` (0.79-0.81 s) 0.65. What remains is the im2col copies and the
  transposed copies XLA makes for the filter-gradient products (their contraction runs over the batch
  and pixels), ~25 % of the step. Choosing the implementation per layer was slower than either everywhere.
  Writing the filter gradient as ``(g^T patches)^T`` instead of ``patches^T g`` (so that the smaller
  operand is the transposed one) was slower in float32 (ratio 0.60 against 0.64 in the same session)
  and, written plainly, fails in bfloat16 (XLA folds the transposes into a product that goes to the
  fallback DotThunk, which has no bfloat16 x bfloat16 -> float32; with optimisation barriers it works,
  see the next point).
  One product for the sibling 1x1 convolutions that read the same input (e.g. mixed0's 64/48/64
  branches as one 176-channel product, forward and backward), timed on its own in bfloat16: 17 % faster
  at 25x25x288, 8 % at 12x12x768, 15 % slower at 5x5x2048; those groups are a quarter to a third of the
  FLOPs, so a few per cent of the step at most: not built (re-timed 2026-12-14 after the changes below,
  forward and backward of all ten groups: about 10 ms of a 0.9 s step, and 0.7 ms slower per 5x5 group). Re-measured 2026-12-14: float32 0.636
  (ours 1.58-1.64 s per step, Keras 1.00-1.12 s), bfloat16 against Keras float32 0.943.
- 2026-12-14, the bfloat16 step from ~1.0 s to 0.84-1.0 s (same-process A/B timings interleaved over 6-8
  rounds, since the machine's speed drifted by 10-20 % within minutes):
  * max-pool gradient from the first maximum's tap index (int8) instead of a running "taken" mask,
    average-pool gradient as a box sum of ``g / counts`` instead of the autodiff transpose (9 padded
    copies), and the bfloat16 im2col gathered as ``uint16`` bits (XLA:CPU computes a bfloat16
    concatenate through float32): together 997 -> 963 ms;
  * the filter gradient as ``(g^T patches)^T`` with optimisation barriers wherever ``C_out < K``
    (bfloat16 only): 963 -> 915 ms, and 924 -> 856 ms in a later A/B. Limiting it to ``C_out >= 96``
    or to the layers after the stem was no better (914 vs 877, 904 vs 899 ms);
  * the mixed blocks' pool branch as 1x1 conv then average pool (the same linear map; the pool runs on
    32-192 channels instead of 192-2048, and the gradient reaching mixed0's max pool comes straight from
    products, so its backward fusion stops recomputing the pool: 35 -> 6 ms in the profile): ratio
    1.00 -> 1.03;
  * Dense layers in float32 with matrix-product convolutions (XLA:CPU upcast them anyway, after
    rounding the weights every step): within the noise.
  Tried and dropped: a channel-major (C, B, H, W) layout for the whole matmul path (one convolution
  forward and backward 0.64-0.91x as fast as NHWC: slicing the minor axes makes im2col slower, and the
  bfloat16 filter-gradient product with both operands contracted on their minor axis is no faster than
  a transposed copy plus the plain product); im2col by OR-ing channel-padded ``uint16`` taps (one
  fusion, but the step 18 % slower), by a gather (3-6x slower than the concatenate), by
  dynamic-update-slices (upcast to float32, 5x slower); bfloat16 results from the products (upcast:
  1.7-2x slower); ``--xla_cpu_experimental_ynn_fusion_type`` sets (1.38-1.62 s against 0.88-0.94 s);
  the concurrency-optimised scheduler (no change); the transposed filter gradient in float32 (5 %
  slower). What limits the step now: XLA:CPU never fuses a concatenate, so im2col takes three passes
  (the tap slices, each recomputing BatchNorm and ReLU, the concatenate, and the ``uint16`` ->
  bfloat16 reinterpretation, which XLA emits as a copy); the filter-gradient products with 32-64 output
  channels run at ~100 GFLOP/s; and the thunk runtime runs independent ops concurrently on the 2 cores,
  so they share the ~10 GB/s of memory bandwidth (a profile's op times add up to 1.4x the wall time).
  Ratios after these changes (``python -m benchmarks.train_step --dtype bfloat16``, three runs):
  **1.03, 0.98, 1.09** against Keras float32; float32 against float32 0.69-0.71 (ours 1.38-1.43 s,
  Keras 0.92-1.06 s per step); bfloat16 against Keras ``mixed_bfloat16`` 0.74 (0.84-0.92 s against
  0.60-0.65 s). Three more runs in a later session (same code): bfloat16 1.10, 1.03, 1.08; float32
  0.73.
- 2026-12-14, later: the row-shift form of the 3x3 and 5x5 stride-1 convolutions (``posenet.conv``,
  ``ConvGeometry.shift_rows``): im2col of the ``kw`` column taps only, one product against the kernel
  arranged as ``(kw*C_in, kh*C_out)``, and the ``kh`` kernel rows applied as row shifts of that product's
  output, summed in the consumer's fusion. A third (3x3) or a fifth (5x5) of the im2col copies, for
  ``(kh - 1) / H'`` extra products. Same-process A/B (8 rounds): bfloat16 923 -> 812 ms and 840 -> 774 ms,
  float32 1313 -> 1221 ms and 1338 -> 1266 ms. By layer choice (bfloat16, one A/B): everywhere 790 ms,
  where it adds <= 10 % of the products 790, <= 20 % 774 (the default, ``MAX_ROW_SHIFT_OVERHEAD``:
  all but mixed9/10's 3x3 on the 5x5 grid, 40 %), none 840. Timed alone, the stem's convolutions were
  1.7x and the 35x35 grid's 3x3 and 5x5 ones 1.2-4x faster, while the full output-shift form of the
  7x1 kernels was 1.5-1.9x slower. Benchmark after it: bfloat16 against Keras float32 **1.14, 1.14,
  1.19** (ours 0.78-0.81 s, Keras 0.89-0.97 s per step); float32 against float32 **0.75** (1.18 s against
  0.89 s); bfloat16 against Keras ``mixed_bfloat16`` 0.84 (0.78 s against 0.66 s).
- 2026-12-14, later still: page faults. Each step made ~151,000 minor page faults (0.62 GB; float32
  199,000) and spent ~0.3 s of kernel time (float32 0.38-0.46 s) against ~1.3 s of user time: XLA:CPU
  takes its buffers from malloc on every call, and glibc serves blocks over 32 MB from fresh mmaps and
  hands memory freed in a thread's arena back to the kernel, so every step faults and zeroes its pages
  again (one (96792, 192) x (192, 96) bfloat16 product alone, 37 MB of float32 output: 9,075 faults,
  24 ms against 12 ms without them). The
  ``mallopt`` settings of ``posenet.host_memory`` (no mmap blocks, one arena, 2 GiB trim threshold; all
  three needed) leave no faults and 7-13 ms of kernel time: bfloat16 steps 846-905 -> 746-769 ms,
  float32 1274-1323 -> 1059-1089 ms (same machine, one process each). Applied to the whole benchmark
  process, they slowed the Keras side sharing it by ~10 % (7.1-7.7 against 8.1-8.5 images/s) while
  Keras alone is unaffected (TensorFlow's allocator caches: ~300 faults a step either way), so Keras now
  runs in its own process. Ratios after it: bfloat16 against Keras float32 **1.25, 1.20, 1.16, 1.13,
  1.18** (1.17 in the same session without the setting; ours alone, ``--skip-keras``: 9.7 and 10.6
  images/s with it, 8.4 and 8.9 without); float32 against float32 0.75, 0.53, 0.76, **0.81, 0.83** (the 0.53:
  ours at 1.75 s a step, in a spell when the machine ran slow; 0.74 without the setting); bfloat16 against Keras
  ``mixed_bfloat16`` 0.86.
- At width 0.25 (the demo's network) ``lax.conv`` is faster (0.31 s vs 0.40 s per batch-32 step at
  139x139): with 8-96 channels the copies dominate; hence ``auto`` = matmul in float32 from width 0.5
  only. In bfloat16 matmul wins at width 0.25 too (batch 16, 139x139: 94 images/s against 79 for float32
  ``lax.conv`` and 51 for bfloat16 ``lax.conv``), so ``auto`` picks it for bfloat16 at any width.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

# XLA:CPU flag sets tried (results in the module docstring); "default" is what a plain `import jax` gets.
XLA_PRESETS = {
    "default": "",
    # YNNPACK (XNNPACK's successor) runs convolutions, dots and reductions by default in this jaxlib;
    # these keep it for convolutions and dots only, or switch it off (XLA's own emitters / Eigen).
    "ynn_conv_dot": "--xla_cpu_experimental_ynn_fusion_type=individual_convolution,individual_dot",
    "no_ynn": "--xla_cpu_experimental_ynn_fusion_type=",
    "onednn": "--xla_cpu_use_onednn=true --xla_cpu_experimental_onednn_custom_call=true",
    "xnnpack": "--xla_cpu_use_xnnpack=true",
    "fast_math": "--xla_cpu_enable_fast_math=true",
}


def _parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--resolution", type=int, default=224)
    p.add_argument("--steps", type=int, default=3, help="timed steps per side per round")
    p.add_argument("--rounds", type=int, default=4, help="interleaved timing rounds")
    p.add_argument("--warmup", type=int, default=2, help="untimed steps per side after compilation")
    p.add_argument("--dtype", default="float32", choices=["float32", "bfloat16"], help="Flax compute dtype")
    p.add_argument("--width", type=float, default=1.0, help="Flax width multiplier (Keras has 1.0 only)")
    p.add_argument("--xla-preset", default="default", choices=sorted(XLA_PRESETS))
    p.add_argument("--conv-impl", default="auto", choices=["xla", "matmul", "auto"], help="config.model.conv_impl")
    p.add_argument("--keras-policy", default="float32", choices=["float32", "mixed_bfloat16"],
                   help="Keras dtype policy (mixed_bfloat16: bfloat16 compute, float32 variables)")
    p.add_argument("--skip-keras", action="store_true", help="time the Flax side only (ratio is null)")
    p.add_argument("--keep-freed-memory", action=argparse.BooleanOptionalAction, default=True,
                   help="posenet.host_memory.keep_freed_memory() for our process (Keras runs in its own, "
                        "with the default malloc settings); default on")
    return p.parse_args()


ARGS = _parse() if __name__ == "__main__" else None
if ARGS is not None and XLA_PRESETS[ARGS.xla_preset]:
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + XLA_PRESETS[ARGS.xla_preset]).strip()
if ARGS is not None and ARGS.keep_freed_memory:  # before JAX starts its threads
    from posenet.host_memory import keep_freed_memory

    ARGS.keep_freed_memory = keep_freed_memory()

import jax  # noqa: E402
import numpy as np  # noqa: E402


def _config(args):
    import ml_collections

    c = ml_collections.ConfigDict()
    c.seed = 0
    c.lam = 200.0
    c.loss = "motor_mse"
    c.beta = 1.0
    c.homoscedastic_init_s_t = 0.0
    c.homoscedastic_init_s_q = -3.0
    c.model = ml_collections.ConfigDict(
        dict(width=args.width, head="paper", dropout=0.0, dtype=args.dtype, num_classes=1000, pretrained_weights="",
             conv_impl=getattr(args, "conv_impl", "auto"))
    )
    c.optimizer = ml_collections.ConfigDict(
        dict(learning_rate=1e-4, decay_steps=10000, decay_rate=0.9, staircase=True, grad_clip_norm=0.0)
    )
    return c


def _batch(args):
    import cga

    rng = np.random.default_rng(0)
    b, s = args.batch, args.resolution
    position = rng.normal(0, 10, (b, 3)).astype(np.float32)
    q = rng.normal(size=(b, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    motor = np.asarray(cga.motor_from_pose(position, q, 200.0).coeffs, np.float32)
    images = rng.uniform(0, 1, (b, s, s, 3)).astype(np.float32)
    return {"image": images, "motor": motor, "target_position": position, "orientation": q}


class FlaxSide:
    def __init__(self, args, batch):
        from posenet.train import create_train_state, train_step

        t0 = time.perf_counter()
        self.state = create_train_state(jax.random.key(0), _config(args), batch["image"].shape)
        self.batch = jax.device_put({k: v for k, v in batch.items()})
        self.step = jax.jit(train_step, donate_argnums=0)
        self.state, m = self.step(self.state, self.batch)
        jax.block_until_ready(m["loss"])
        self.compile_s = time.perf_counter() - t0

    def run(self, n) -> float:
        """Runs ``n`` steps; returns their wall time in seconds."""
        t0 = time.perf_counter()
        for _ in range(n):
            self.state, m = self.step(self.state, self.batch)
        jax.block_until_ready(m["loss"])
        return time.perf_counter() - t0


class KerasSide:
    def __init__(self, args, batch):
        import keras

        t0 = time.perf_counter()
        keras.utils.set_random_seed(0)
        keras.mixed_precision.set_global_policy(args.keras_policy)
        s = args.resolution
        base = keras.applications.InceptionV3(
            classifier_activation=None, weights=None, input_tensor=keras.Input(shape=(s, s, 3))
        )
        x = keras.layers.Dense(2048)(base.layers[-1].output)
        out = keras.layers.Dense(8, dtype="float32")(x)  # float32 outputs for the loss, as Keras advises
        self.model = keras.Model(inputs=base.input, outputs=out)
        schedule = keras.optimizers.schedules.ExponentialDecay(1e-4, decay_steps=10000, decay_rate=0.9, staircase=True)
        self.model.compile(optimizer=keras.optimizers.Adam(learning_rate=schedule), loss="mse")
        self.x, self.y = batch["image"], batch["motor"]
        self.model.train_on_batch(self.x, self.y)
        self.compile_s = time.perf_counter() - t0

    def run(self, n) -> float:
        """Runs ``n`` steps; returns their wall time in seconds."""
        t0 = time.perf_counter()
        for _ in range(n):
            loss = self.model.train_on_batch(self.x, self.y)
        float(np.asarray(loss))
        return time.perf_counter() - t0


def _keras_worker(conn, args_dict, batch) -> None:
    """Body of the Keras process: build :class:`KerasSide`, then run steps on request until told to stop."""
    side = KerasSide(argparse.Namespace(**args_dict), batch)
    conn.send(side.compile_s)
    while (steps := conn.recv()) is not None:
        conn.send(side.run(steps))


class KerasProcess:
    """:class:`KerasSide` in a process of its own (started with ``spawn``, so a fresh interpreter with
    the C library's default malloc settings and TensorFlow's own threads, none of JAX's), driven step
    batch by step batch so that the rounds still interleave with ours."""

    def __init__(self, args, batch):
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_keras_worker, args=(child, vars(args), batch), daemon=True)
        self._proc.start()
        self.compile_s = self._conn.recv()

    def run(self, n) -> float:
        self._conn.send(n)
        return self._conn.recv()

    def close(self) -> None:
        self._conn.send(None)
        self._proc.join(timeout=60)


def main(args) -> dict:
    batch = _batch(args)
    sides = {"flax": FlaxSide(args, batch)}
    if not args.skip_keras:
        sides["keras"] = KerasProcess(args, batch)
    for side in sides.values():
        side.run(args.warmup)
    rates = {name: [] for name in sides}
    for r in range(args.rounds):
        order = list(sides) if r % 2 == 0 else list(sides)[::-1]
        for name in order:
            dt = sides[name].run(args.steps)
            rates[name].append(args.batch * args.steps / dt)
            print(f"round {r} {name}: {1000 * dt / args.steps:.0f} ms/step, {rates[name][-1]:.2f} images/s", flush=True)
    if "keras" in sides:
        sides["keras"].close()
    flax_rate = statistics.median(rates["flax"])
    keras_rate = statistics.median(rates["keras"]) if "keras" in rates else None
    device = jax.devices()[0]
    return {
        "flax_images_per_s": round(flax_rate, 3),
        "keras_images_per_s": None if keras_rate is None else round(keras_rate, 3),
        "ratio": None if keras_rate is None else round(flax_rate / keras_rate, 3),
        "batch": args.batch,
        "resolution": args.resolution,
        "device": f"{device.platform}:{getattr(device, 'device_kind', '')} ({os.cpu_count()} cpus)",
        "flax_dtype": args.dtype,
        "flax_conv_impl": args.conv_impl,
        "keras_policy": args.keras_policy,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "keep_freed_memory": bool(getattr(args, "keep_freed_memory", False)),
        "flax_compile_s": round(sides["flax"].compile_s, 1),
        "keras_build_s": None if "keras" not in sides else round(sides["keras"].compile_s, 1),
    }


if __name__ == "__main__":
    result = main(ARGS)
    sys.stdout.flush()
    print(json.dumps(result))
