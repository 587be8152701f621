"""Training throughput: our Flax CGA-PoseNet against the authors' Keras model, same machine, same run.

Both sides train the paper's network (Inception v3 from scratch, weights=None; head on the 1000 logits:
Dense(2048) -> Dense(8); MSE on the 8 motor coefficients; Adam with the notebook's exponential decay) on
the same random batch of ``--batch`` images of ``--resolution`` squared. After ``--warmup`` untimed steps
(compilation first) the two are timed in ``--rounds`` interleaved rounds of ``--steps`` steps each, so that
load from other processes hits both alike; each figure is the median over rounds of images per second.
Keras runs the notebook's model compiled with Keras' defaults (a ``tf.function`` graph) in a spawned
process (default malloc settings), driven round by round over a pipe; ours first applies
:func:`posenet.cpu.host_memory.keep_freed_memory` (``--no-keep-freed-memory``: malloc as is).

Flags: ``--dtype``, ``--width`` (ours; Keras has width 1.0 only), ``--conv-impl``, ``--keras-policy``,
``--xla-preset`` (:data:`benchmarks.prelude.XLA_PRESETS`, set before JAX starts), ``--skip-keras`` (ours only). ``--quick``:
a smoke run of the same code with :data:`QUICK` (explicit flags win; not benchmark figures): batch 2 at
75x75, 2 rounds of 1 step and ``--skip-keras`` (``--no-skip-keras`` keeps Keras, whose first step alone,
tracing the gradient graph, takes over a minute of CPU even at that size).

CPU: ``python -m benchmarks.train_step [--batch 8] [--resolution 224] [--dtype bfloat16]``; GPU: ``--batch
64 --dtype bfloat16`` (``--skip-keras`` without TensorFlow). Last line: one JSON object ``{"flax_images_per_s",
"keras_images_per_s", "ratio", "batch", "resolution", "device", ...}`` (Keras' null when skipped).
Results and what was tried: docs/2026-12-cpu-performance.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from benchmarks import prelude
from benchmarks.prelude import MIN_RESOLUTION

# --quick (tests/benchmarks/test_quick.py): the same code path at the smallest sizes, Flax side only.
QUICK = {"batch": 2, "resolution": MIN_RESOLUTION, "steps": 1, "rounds": 2, "warmup": 1, "skip_keras": True}


def _parser() -> argparse.ArgumentParser:
    """This benchmark's own arguments (``benchmarks.prelude`` adds the shared ones and ``--quick``)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--resolution", type=int, default=224)
    p.add_argument("--steps", type=int, default=3, help="timed steps per side per round")
    p.add_argument("--rounds", type=int, default=4, help="interleaved timing rounds")
    p.add_argument("--warmup", type=int, default=2, help="untimed steps per side after compilation")
    p.add_argument("--dtype", default="float32", choices=["float32", "bfloat16"], help="Flax compute dtype")
    p.add_argument("--width", type=float, default=1.0, help="Flax width multiplier (Keras has 1.0 only)")
    p.add_argument("--conv-impl", default="auto", choices=["xla", "matmul", "auto"], help="config.model.conv_impl")
    p.add_argument("--skip-keras", action=argparse.BooleanOptionalAction, default=False,
                   help="time the Flax side only (ratio is null); --no-skip-keras keeps Keras under --quick")
    return p


ARGS = prelude.parse(_parser(), QUICK) if __name__ == "__main__" else None  # before JAX is imported

import jax  # noqa: E402
import numpy as np  # noqa: E402


def _config(args):
    """The default config, with the settings the Keras side mirrors spelled out."""
    from configs import default

    c = default.get_config()
    c.seed = 0
    c.lam = 200.0  # as in _batch
    c.loss = "motor_mse"
    c.model.update(width=args.width, head="paper", dropout=0.0, dtype=args.dtype, num_classes=1000,
                   pretrained_weights="", conv_impl=args.conv_impl)
    c.optimizer.update(learning_rate=1e-4, decay_steps=10000, decay_rate=0.9, staircase=True,
                       grad_clip_norm=0.0, adam_epsilon=1e-7, weight_decay=0.0, ema_decay=0.0)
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
        from posenet.steps import create_train_state, train_step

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
    """The authors' notebook model (random weights) trained with ``train_on_batch``: Adam, the notebook's
    schedule, MSE."""

    def __init__(self, args, batch):
        import keras  # TensorFlow's, only in the Keras side's own process

        t0 = time.perf_counter()
        self.model = prelude.notebook_keras_model(args)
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


def main(args) -> dict:
    batch = _batch(args)
    sides = {"flax": FlaxSide(args, batch)}
    if not args.skip_keras:
        sides["keras"] = prelude.SpawnedSide(KerasSide, args, batch)
    rates = prelude.time_rounds(sides, args, "step")
    return {**prelude.common_result(rates, sides, args), "flax_dtype": args.dtype, "flax_conv_impl": args.conv_impl,
            "keras_policy": args.keras_policy}


if __name__ == "__main__":
    result = main(ARGS)
    sys.stdout.flush()
    print(json.dumps(result))
