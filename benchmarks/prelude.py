"""What the benchmarks that time us against Keras share: what must happen before JAX is imported (the
XLA:CPU flag presets, ``--xla-preset``; the malloc setting, ``--keep-freed-memory``), the Keras dtype
policy, ``--quick`` (the defaults a benchmark's ``QUICK`` gives, explicit flags winning), the other side
in a spawned process (:class:`SpawnedSide`) and the interleaved timing rounds (:func:`time_rounds`).

    parser = argparse.ArgumentParser(...)
    ...  # the benchmark's own arguments
    ARGS = prelude.parse(parser, QUICK) if __name__ == "__main__" else None  # applies them
    import jax  # noqa: E402  (after the XLA flags are set)
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import statistics
from typing import Sequence

# XLA:CPU flag sets tried (results in docs/2026-12-cpu-performance.md); "default" is what a plain
# `import jax` gets.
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
MIN_RESOLUTION = 75  # keras.applications.InceptionV3 (and posenet.inception.MIN_INPUT_SIZE) refuse smaller


def add_shared_arguments(parser: argparse.ArgumentParser, quick: dict) -> None:
    """``--xla-preset``, ``--keras-policy``, ``--keep-freed-memory`` and ``--quick`` (settings ``quick``)."""
    parser.add_argument("--xla-preset", default="default", choices=sorted(XLA_PRESETS))
    parser.add_argument("--keras-policy", default="float32", choices=["float32", "mixed_bfloat16"],
                        help="Keras dtype policy (mixed_bfloat16: bfloat16 compute, float32 variables)")
    parser.add_argument("--keep-freed-memory", action=argparse.BooleanOptionalAction, default=True,
                        help="posenet.cpu.host_memory.keep_freed_memory() for our process (Keras runs in its own, "
                             "with the default malloc settings); default on")
    parser.add_argument("--quick", action="store_true", help=f"smoke-run settings {quick} (explicit flags win)")


def parse(parser: argparse.ArgumentParser, quick: dict, argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line (default ``sys.argv[1:]``) with :func:`add_shared_arguments`, ``--quick``'s defaults,
    and then applied: the preset's ``XLA_FLAGS`` set and the malloc setting made, before JAX starts."""
    add_shared_arguments(parser, quick)
    if parser.parse_known_args(argv)[0].quick:
        parser.set_defaults(**quick)
    args = parser.parse_args(argv)
    if XLA_PRESETS[args.xla_preset]:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + XLA_PRESETS[args.xla_preset]).strip()
    if args.keep_freed_memory:  # before JAX starts its threads
        # imported only now: posenet's package imports JAX, which must start after XLA_FLAGS is set
        from posenet.cpu.host_memory import keep_freed_memory

        args.keep_freed_memory = keep_freed_memory()
    return args


def _spawned_worker(conn, make, args_dict: dict, data) -> None:
    """Body of a :class:`SpawnedSide`'s process: ``make(args, data)``, then its ``run`` on request."""
    side = make(argparse.Namespace(**args_dict), data)
    conn.send(side.compile_s)
    while (count := conn.recv()) is not None:
        conn.send(side.run(count))


class SpawnedSide:
    """A timing side (``make(args, data)``: an object with ``compile_s`` and ``run(n) -> seconds``, e.g. the
    Keras model) in a process of its own, started with ``spawn``: a fresh interpreter with the C library's
    default malloc settings and TensorFlow's own threads, none of JAX's; driven ``n`` at a time so that
    its rounds interleave with ours."""

    def __init__(self, make, args: argparse.Namespace, data):
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_spawned_worker, args=(child, make, vars(args), data), daemon=True)
        self._proc.start()
        self.compile_s = self._conn.recv()

    def run(self, n: int) -> float:
        self._conn.send(n)
        return self._conn.recv()

    def close(self) -> None:
        self._conn.send(None)
        self._proc.join(timeout=60)


def time_rounds(sides: dict, args: argparse.Namespace, unit: str) -> dict[str, list[float]]:
    """Each side's images per second in each of ``args.rounds`` interleaved rounds (the order reversed
    every other round) of ``args.steps`` ``unit`` s of ``args.batch`` images, after ``args.warmup``;
    closes the spawned sides."""
    for side in sides.values():
        side.run(args.warmup)
    rates = {name: [] for name in sides}
    for r in range(args.rounds):
        for name in (list(sides) if r % 2 == 0 else list(sides)[::-1]):
            dt = sides[name].run(args.steps)
            rates[name].append(args.batch * args.steps / dt)
            print(f"round {r} {name}: {1000 * dt / args.steps:.0f} ms/{unit}, {rates[name][-1]:.2f} images/s", flush=True)
    for side in sides.values():
        if isinstance(side, SpawnedSide):
            side.close()
    return rates


def common_result(rates: dict[str, list[float]], sides: dict, args: argparse.Namespace) -> dict:
    """The keys every Keras-comparing benchmark's JSON has: the median images per second of ``"flax"`` and
    ``"keras"`` (None when skipped) and their ratio, batch, resolution, device, XLA flags, the malloc
    setting, and the two sides' compile / build seconds."""
    import jax  # started by now (after parse()); imported here, since this module must not start it

    flax = statistics.median(rates["flax"])
    keras = statistics.median(rates["keras"]) if "keras" in rates else None
    device = jax.devices()[0]
    return {
        "flax_images_per_s": round(flax, 3),
        "keras_images_per_s": None if keras is None else round(keras, 3),
        "ratio": None if keras is None else round(flax / keras, 3),
        "batch": args.batch, "resolution": args.resolution,
        "device": f"{device.platform}:{getattr(device, 'device_kind', '')} ({os.cpu_count()} cpus)",
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "keep_freed_memory": bool(getattr(args, "keep_freed_memory", False)),
        "flax_compile_s": round(sides["flax"].compile_s, 1),
        "keras_build_s": None if "keras" not in sides else round(sides["keras"].compile_s, 1),
    }


def notebook_keras_model(args: argparse.Namespace):
    """The authors' notebook model with random weights, in ``args.keras_policy``: Keras' InceptionV3 on
    ``args.resolution`` px, its 1000 logits -> Dense(2048) -> Dense(8) (float32 outputs, as Keras advises
    for the loss). Imports Keras (TensorFlow): call it in the spawned process."""
    import keras  # TensorFlow's, only in the Keras side's own process

    keras.utils.set_random_seed(0)
    keras.mixed_precision.set_global_policy(args.keras_policy)
    s = args.resolution
    base = keras.applications.InceptionV3(classifier_activation=None, weights=None,
                                          input_tensor=keras.Input(shape=(s, s, 3)))
    x = keras.layers.Dense(2048)(base.layers[-1].output)
    return keras.Model(inputs=base.input, outputs=keras.layers.Dense(8, dtype="float32")(x))
