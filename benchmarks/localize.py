"""Inference throughput: ``experiments.inference.run_lib.Run.predict`` against the authors' Keras model's ``predict``.

Both sides run the paper's network (Inception v3 from scratch, weights=None; head on the 1000 logits:
Dense(2048) -> Dense(8)) on one prepared batch of ``--batch`` float32 images of ``--resolution`` (224)
squared. Ours is :meth:`experiments.inference.run_lib.Run.predict` (what ``experiments.localize`` calls on prepared
images: :func:`posenet.forward.make_inference_fn`, the fetch to the host, the position normalisation
undone) on a random-weight state of ``configs.default`` with the scene configs' model (width 1.0, "paper"
head, ``--dtype``); Keras' is ``model.predict`` in a spawned process (default malloc settings) driven over
a pipe. After compilation and ``--warmup`` untimed batches, the sides are timed in ``--rounds`` interleaved
rounds of ``--steps`` batches (alternating order); each figure is the median over rounds of images per
second, with the best rounds too (``ratio_best_rounds``: Keras' rounds are bimodal on the 2-core machine).

Flags: ``--convolutions`` (``posenet.forward.CONVOLUTIONS``), ``--compare-convolutions KIND ...`` (more
fast-path sides, JSON ``<kind>_images_per_s``), ``--path fast|plain|both`` (``plain``: the jitted
``posenet.steps.inference_step``; ``both`` adds ``plain_images_per_s``, ``fast_over_plain``), ``--dtype``,
``--keras-policy``, ``--xla-preset`` (:data:`benchmarks.prelude.XLA_PRESETS`), ``--keep-freed-memory``,
``--skip-keras``. ``--quick``: a smoke run of the same code with :data:`QUICK` (explicit flags win; not
benchmark figures): batch 2 at 75x75, 2 rounds of 1 batch, Keras kept.

``python -m benchmarks.localize [--dtype bfloat16]``. Last line: one JSON object ``{"flax_images_per_s",
"keras_images_per_s", "ratio", "batch", "dtype", "device", ...}``; results: docs/2026-12-cpu-performance.md.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from benchmarks import prelude
from benchmarks.prelude import MIN_RESOLUTION

RESOLUTION = 224  # default --resolution, the scene configs' image_size
# --quick (tests/benchmarks/test_quick.py): the same code path at the smallest sizes, Keras kept.
QUICK = {"batch": 2, "resolution": MIN_RESOLUTION, "steps": 1, "rounds": 2, "warmup": 1}


def _parser() -> argparse.ArgumentParser:
    """This benchmark's own arguments (``benchmarks.prelude`` adds the shared ones and ``--quick``)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--resolution", type=int, default=RESOLUTION, help=f"image side, px (at least {MIN_RESOLUTION})")
    p.add_argument("--steps", type=int, default=1, help="timed batches per side per round")
    p.add_argument("--rounds", type=int, default=8, help="interleaved timing rounds")
    p.add_argument("--warmup", type=int, default=1, help="untimed batches per side after compilation")
    p.add_argument("--path", default="fast", choices=["fast", "plain", "both"],
                   help="our inference function: make_inference_fn (fast), jitted inference_step (plain), or both")
    p.add_argument("--convolutions", default="auto", choices=["auto", "eigen", "winograd", "matmul", "xla"],
                   help="kernels of the fast path (posenet.forward.CONVOLUTIONS)")
    p.add_argument("--compare-convolutions", nargs="*", default=[],
                   choices=["eigen", "winograd", "matmul", "xla"],
                   help="more fast-path sides with these kernels, timed in the same rounds")
    p.add_argument("--dtype", default="float32", choices=["float32", "bfloat16"], help="our compute dtype")
    p.add_argument("--skip-keras", action="store_true", help="time our side only (ratio is null)")
    return p


ARGS = prelude.parse(_parser(), QUICK) if __name__ == "__main__" else None  # before JAX is imported

import jax  # noqa: E402
import numpy as np  # noqa: E402


def _config(args):
    """The default config with the scene configs' model (width 1.0, "paper" head), random weights."""
    from configs import default

    c = default.get_config()
    c.seed = 0
    c.image_size = args.resolution
    c.model.update(width=1.0, head="paper", dropout=0.0, dtype=args.dtype, num_classes=1000,
                   pretrained_weights="")
    return c


def _images(args) -> np.ndarray:
    """A prepared batch: Inception preprocessing's range [-1, 1], float32 (B, S, S, 3), S = ``--resolution``."""
    rng = np.random.default_rng(0)
    return rng.uniform(-1, 1, (args.batch, args.resolution, args.resolution, 3)).astype(np.float32)


class FlaxSide:
    """:meth:`experiments.inference.run_lib.Run.predict` on a random-weight run, compiled and warmed up on
    construction."""

    def __init__(self, args, images, plain=False, convolutions=None):
        from datasets.targets import PositionNormalization
        from experiments.inference.run import Run
        from posenet.steps import create_train_state

        t0 = time.perf_counter()
        config = _config(args)
        state = create_train_state(jax.random.key(0), config, images.shape)
        self.run_ = Run(workdir="(random weights)", config=config, state=state,
                        normalization=PositionNormalization.identity(),
                        input_format={"short_side": 256, "jpeg_quality": 95}, checkpoint="none", step=0,
                        batch_size=args.batch, convolutions=convolutions or args.convolutions)
        if plain:
            from posenet.steps import inference_step

            step = jax.jit(inference_step)
            self.run_._step_fn = lambda padded: step(state, padded)
        self.images = images
        self.run_.predict(self.images)
        self.compile_s = time.perf_counter() - t0

    def run(self, n) -> float:
        """Runs ``n`` batches (each fetched to the host, as ``Run.predict`` returns NumPy); wall seconds."""
        t0 = time.perf_counter()
        for _ in range(n):
            self.run_.predict(self.images)
        return time.perf_counter() - t0


class KerasSide:
    """The authors' notebook model (random weights) and ``model.predict``."""

    def __init__(self, args, images):
        t0 = time.perf_counter()
        self.model = prelude.notebook_keras_model(args)
        self.images, self.batch = images, args.batch
        self.model.predict(self.images, batch_size=self.batch, verbose=0)
        self.compile_s = time.perf_counter() - t0

    def run(self, n) -> float:
        """Runs ``n`` batches; returns their wall time in seconds."""
        t0 = time.perf_counter()
        for _ in range(n):
            out = self.model.predict(self.images, batch_size=self.batch, verbose=0)
        float(np.asarray(out).sum())
        return time.perf_counter() - t0


def main(args) -> dict:
    images = _images(args)
    sides = {"flax": FlaxSide(args, images, plain=args.path == "plain")}
    if args.path == "both":
        sides["plain"] = FlaxSide(args, images, plain=True)
    for kind in args.compare_convolutions:
        sides[kind] = FlaxSide(args, images, convolutions=kind)
    if not args.skip_keras:
        sides["keras"] = prelude.SpawnedSide(KerasSide, args, images)
    rates = prelude.time_rounds(sides, args, "batch")
    median = {name: statistics.median(r) for name, r in rates.items()}
    extra = {} if "plain" not in median else {
        "plain_images_per_s": round(median["plain"], 3), "fast_over_plain": round(median["flax"] / median["plain"], 3)}
    for kind in args.compare_convolutions:
        extra[f"{kind}_images_per_s"] = round(median[kind], 3)
    if "keras" in rates:  # Keras' rounds are bimodal (about 0.8 s or 1.3 s a batch): its best round too
        best = {name: max(r) for name, r in rates.items()}
        extra.update(flax_best_round_images_per_s=round(best["flax"], 3),
                     keras_best_round_images_per_s=round(best["keras"], 3),
                     ratio_best_rounds=round(best["flax"] / best["keras"], 3))
    return {**prelude.common_result(rates, sides, args), "dtype": args.dtype, "keras_dtype": args.keras_policy,
            "rounds": args.rounds, "path": args.path, "convolutions": args.convolutions, **extra}

if __name__ == "__main__":
    result = main(ARGS)
    print(f"ours (Run.predict, {ARGS.path}, {ARGS.dtype}) {result['flax_images_per_s']} images/s, Keras predict "
          f"({ARGS.keras_policy}) {result['keras_images_per_s']} images/s: ratio {result['ratio']}", flush=True)
    print(json.dumps(result))
