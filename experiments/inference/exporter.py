"""Exporting a trained run as one file that runs without this project (``python -m experiments.export``).

``jax.export`` serialises the run's jitted inference (StableHLO, the parameters as constants) with a
symbolic batch size, so that a program with only ``jax`` and ``numpy`` can load it and predict poses::

    exported = jax.export.deserialize(bytearray(open("model.jaxexport", "rb").read()))
    out = exported.call(images)   # images float32 (B, S, S, 3), prepared; any B >= 1

``out`` is a dict of float32 arrays (:func:`inference_function`): ``motor`` ``(B, 8)`` (the network's raw
motor, target space, order ``[1, e12, e13, e14, e23, e24, e34, e1234]``), ``position`` ``(B, 3)`` (camera
centre, world metres: the normalisation is undone inside) and ``quaternion`` ``(B, 4)`` (camera-to-world
``(w, x, y, z)``, unit, ``w >= 0``); a run with a learned variance (``config.model.uncertainty``) adds
``position_sigma_m`` and ``rotation_sigma_deg`` ``(B,)`` (:data:`SIGMA_OUTPUTS`). ``<out>.json`` beside the file says what the function expects and
returns and how to prepare an image (:func:`describe`). ``--platforms=cpu,cuda`` lowers for several
backends at once (:func:`export_run`); ``--saved_model=DIR`` also writes a TensorFlow SavedModel
(:func:`write_saved_model`).

Library: :func:`export_workdir` (what the command does) and :func:`write_export` (an already loaded
``experiments.inference.run_lib.Run``).
"""

from __future__ import annotations

import json
import os
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
from absl import logging

import cga
from experiments.inference import estimate
from experiments.inference import run as run_lib
from posenet.cpu import conv as posenet_conv
from posenet import inception as posenet_inception
from posenet import steps
from posenet import uncertainty

PLATFORMS = ("cpu", "cuda", "rocm", "tpu")  # what jax.export lowers for
INPUT_NAME = "images"
OUTPUT_SIZES = {"motor": 8, "position": 3, "quaternion": 4}
SIGMA_OUTPUTS = {  # the learned variance's outputs, shape (B,) each
    "position_sigma_m": "predicted RMS position error, metres (the learned motor variance, propagated)",
    "rotation_sigma_deg": "predicted RMS rotation error, degrees (geodesic angle)",
}
METADATA_SUFFIX = ".json"
SAVED_MODEL_SIGNATURE = "serving_default"


def inference_function(run: run_lib.Run) -> Callable[[jax.Array], dict[str, jax.Array]]:
    """The run's inference as a pure function of the images, the restored state and the normalisation
    closed over (so that tracing makes them constants): float32 ``(B, S, S, 3)`` prepared images ->
    ``{"motor": (B, 8), "position": (B, 3) world metres, "quaternion": (B, 4) camera-to-world}``, and
    :data:`SIGMA_OUTPUTS` ``(B,)`` for a run with a learned variance.

    It is ``posenet.steps.inference_step`` on the restored state (EMA parameters when the run kept them),
    the same that ``experiments.inference.run_lib.Run.predict`` jits; only the decoding of positions
    (``position * scale + mean``) runs in float32 here, where ``Run.predict`` decodes in float64 on the
    host: the two agree to float32 rounding of the coordinates, about 1e-7 of their size (fine for local
    scene frames, centimetres for UTM-sized ones of ~1e5 m).
    """
    state = run.state
    mean = jnp.asarray(run.normalization.mean, jnp.float32)
    scale = jnp.float32(run.normalization.scale)

    def predict(images: jax.Array) -> dict[str, jax.Array]:
        out = steps.inference_step(state, images)
        result = {"motor": out["pred_motor"], "position": out["pred_position"] * scale + mean,
                  "quaternion": out["pred_orientation"]}
        if "pred_log_variance" in out:
            sigmas = uncertainty.predicted_error_quantiles(out["pred_motor"], out["pred_log_variance"], run.lam,
                                                           levels=())
            result.update(estimate.in_metres(sigmas["position_sigma"], sigmas["rotation_sigma_deg"], scale))
        return result

    return predict


def parse_platforms(platforms: str | Sequence[str] | None) -> tuple[str, ...] | None:
    """``"cpu,cuda"`` or a sequence -> ``("cpu", "cuda")``; empty or None -> None (the current backend).

    Raises:
      ValueError: a platform jax.export does not lower for, or one named twice.
    """
    if not platforms:
        return None
    names = [p.strip().lower() for p in (platforms.split(",") if isinstance(platforms, str) else platforms)]
    names = [p for p in names if p]
    unknown = [p for p in names if p not in PLATFORMS]
    if unknown or len(set(names)) != len(names):
        raise ValueError(f"--platforms: expected distinct names among {PLATFORMS}, got {platforms!r}")
    return tuple(names) or None


def conv_impls(run: run_lib.Run, platforms: Sequence[str]) -> dict[str, Any]:
    """``{"config", "traced_as", "auto_on"}``: the run's ``conv_impl``, what the trace here used, and what
    ``"auto"`` would pick when traced on each platform's own backend."""
    model = run.config.model
    dtype = posenet_inception.resolve_dtype(model.dtype)

    def pick(backend: str | None = None) -> str:
        return posenet_conv.resolve_conv_impl(model.conv_impl, float(model.width), backend, dtype)

    return {"config": model.conv_impl, "traced_as": pick(), "auto_on": {p: pick(p) for p in platforms}}


def export_run(run: run_lib.Run, platforms: Sequence[str] | None = None) -> jax.export.Exported:
    """:func:`inference_function` exported with a symbolic batch size ``b`` (``b >= 1``) for ``platforms``
    (None: the current backend, what it is traced and checked on).

    Several platforms need no such device here, and the file then runs on any of them, but the network
    is traced once, here: ``config.model.conv_impl="auto"`` picks the convolutions from the current
    backend at trace time (:func:`conv_impls`: im2col matrix products on XLA:CPU for wide or bfloat16
    networks, ``lax.conv`` elsewhere), and that choice holds on every platform of the file: same results
    up to rounding, but not the fastest form off the exporting backend. A warning is logged when a
    platform's ``"auto"`` would pick otherwise; export on each target's backend for the best speed.
    """
    size = run.image_size
    batch = jax.export.symbolic_shape("b")[0]
    spec = jax.ShapeDtypeStruct((batch, size, size, 3), jnp.float32)
    exported = jax.export.export(jax.jit(inference_function(run)), platforms=platforms)(spec)
    impls = conv_impls(run, exported.platforms)
    others = {p: impl for p, impl in impls["auto_on"].items() if impl != impls["traced_as"]}
    if others:
        logging.warning("config.model.conv_impl=%r traced as %r on this %s backend, and the export keeps it on "
                        "every platform; traced on their own backends %s would pick %s (same results, other "
                        "speed): export there for the fastest file", impls["config"], impls["traced_as"],
                        jax.default_backend(), sorted(others), others)
    return exported


def preparation_steps(run: run_lib.Run) -> list[str]:
    """In words, how ``experiments.inference.run_lib.Run.prepare`` makes one input ``(S, S, 3)`` of an image file:
    the dataset's storage (``input_format``), then the evaluation transform of ``config.preprocessing``."""
    size, fmt = run.image_size, run.input_format
    steps = [
        "decode the image as the RGB picture a viewer shows (EXIF orientation applied, alpha over white)",
        f"resize it (bicubic) so that its shorter side is {fmt['short_side']} px, aspect kept, and round-trip it "
        f"through JPEG at quality {fmt['jpeg_quality']} (how the dataset stores its frames)",
    ]
    if run.config.preprocessing == "paper":
        steps += [f"resize the whole image (bilinear) to {size}x{size}, aspect not kept, no crop",
                  "per-image min-max over all pixels and channels: (x - min) / (max - min), in [0, 1] "
                  "(zeros for a constant image)"]
    else:
        steps += [f"crop the central {size}x{size} window (left = (W - {size}) // 2, top = (H - {size}) // 2)",
                  "values x * 2 / 255 - 1, in [-1, 1]"]
    order = run.config.channel_order.upper()
    return steps + [f"stack B images as float32 (B, {size}, {size}, 3), {order} channel order, rows top to bottom"]


def describe(run: run_lib.Run, exported: jax.export.Exported, file_name: str,
             saved_model: str | None = None) -> dict[str, Any]:
    """The JSON-serialisable description written next to the exported file ``file_name``.

    It says what the function expects and returns: image size, how to prepare an image
    (:func:`preparation_steps`), lam, the normalisation, conventions, output shapes, checkpoint, dataset,
    and the jax version and platforms it was exported for. Newer jax versions load files of older ones
    for a while (jax's export compatibility window), not the other way round.
    """
    size = run.image_size
    outputs = {
        "motor": "the network's raw motor (target space: normalised positions), motor order as in conventions",
        "position": "camera centre, world frame, metres (the normalisation undone)",
        "quaternion": "camera-to-world rotation (w, x, y, z), unit, w >= 0",
    }
    return {
        "format": "jax.export (Exported.serialize)",
        "file": file_name,
        "load": "jax.export.deserialize(bytearray(data)).call(images) -> dict of the outputs",
        "dataset": run.config.dataset,
        "workdir": run.workdir,
        "checkpoint": {"kind": run.checkpoint, "step": run.step},
        "image_size": size,
        "preprocessing": run.config.preprocessing,
        "input_format": dict(run.input_format),
        "preparation": preparation_steps(run),
        "input": {"name": INPUT_NAME, "shape": ["b", size, size, 3], "dtype": "float32",
                  "batch": "symbolic b, any b >= 1"},
        "outputs": {**{name: {"shape": ["b", n], "dtype": "float32", "meaning": outputs[name]}
                       for name, n in OUTPUT_SIZES.items()},
                    **({name: {"shape": ["b"], "dtype": "float32", "meaning": meaning}
                        for name, meaning in SIGMA_OUTPUTS.items()} if run.learned_variance else {})},
        "lam": run.lam,
        "position_normalization": run.normalization.to_dict(),
        "position_decoding": "world = normalised * scale + mean (done inside the function)",
        "conventions": {
            "algebra": "G(4,0), e1..e4 square to +1, e4 the origin vector",
            "motor_order": list(cga.MOTOR_BLADE_NAMES),
            "motor": "M = T_t R, T_t = (lam + t e4) / sqrt(lam^2 + |t|^2), t the normalised camera centre",
            "pose": "camera-to-world",
            "position": "camera centre in world coordinates, metres",
            "quaternion": "(w, x, y, z), scalar first, unit, active: rotates camera-frame vectors into the world "
                          "frame like scipy Rotation.from_quat([x, y, z, w]).apply",
        },
        "jax_version": jax.__version__,
        "platforms": list(exported.platforms),
        "exported_on": jax.default_backend(),
        "calling_convention_version": int(exported.calling_convention_version),
        "conv_impl": conv_impls(run, exported.platforms),
        "saved_model": None if saved_model is None else {
            "path": saved_model, "signature": SAVED_MODEL_SIGNATURE, "input": INPUT_NAME,
            "outputs": list(OUTPUT_SIZES) + (list(SIGMA_OUTPUTS) if run.learned_variance else [])},
    }


def write_saved_model(exported: jax.export.Exported, directory: str) -> None:
    """A TensorFlow SavedModel of ``exported`` in ``directory`` (signature :data:`SAVED_MODEL_SIGNATURE`,
    input ``images`` float32 ``(None, S, S, 3)``, outputs ``motor``, ``position``, ``quaternion``), for TF
    Serving and TensorFlow programs. Imports TensorFlow. ``jax2tf`` with native serialisation: one
    ``XlaCallModule`` op holding the same StableHLO. Not for TFLite: its converter does not in general take
    ``XlaCallModule`` ops (not tried here).

    Raises:
      ValueError: ``directory`` exists, is not empty and holds no SavedModel (nothing is overwritten then).
    """
    if os.path.isdir(directory) and os.listdir(directory) and not os.path.exists(
            os.path.join(directory, "saved_model.pb")):
        raise ValueError(f"--saved_model={directory}: the directory is not empty and holds no SavedModel")
    import tensorflow as tf
    from jax.experimental import jax2tf

    size = exported.in_avals[0].shape[1]
    converted = jax2tf.convert(exported.call, polymorphic_shapes=[f"(b, {size}, {size}, 3)"], with_gradient=False,
                               native_serialization_platforms=exported.platforms)
    module = tf.Module()
    module.serve = tf.function(converted, autograph=False, input_signature=[
        tf.TensorSpec([None, size, size, 3], tf.float32, name=INPUT_NAME)])
    tf.saved_model.save(module, directory, signatures={SAVED_MODEL_SIGNATURE: module.serve})


def metadata_path(out: str) -> str:
    """The JSON written next to the exported file ``out``: ``<out>.json``."""
    return os.fspath(out) + METADATA_SUFFIX


def write_export(run: run_lib.Run, out: str, platforms: str | Sequence[str] | None = None,
                 saved_model: str | None = None) -> dict[str, Any]:
    """Exports ``run`` to ``out`` (the serialised function, overwritten) and ``<out>.json`` (returned as a
    dict); optionally a SavedModel in the directory ``saved_model``. Missing parent directories are created.
    ``platforms``: :func:`parse_platforms` of it; None lowers for the current backend.

    Raises:
      ValueError: an unknown platform, or an unusable ``saved_model`` directory.
    """
    exported = export_run(run, parse_platforms(platforms))
    out = os.path.abspath(os.fspath(out))
    os.makedirs(os.path.dirname(out), exist_ok=True)
    if saved_model:
        saved_model = os.path.abspath(os.fspath(saved_model))
        write_saved_model(exported, saved_model)
    with open(out, "wb") as f:
        f.write(exported.serialize())
    meta = describe(run, exported, os.path.basename(out), saved_model or None)
    with open(metadata_path(out), "w") as f:
        json.dump(meta, f, indent=2)
    return meta


def export_workdir(workdir: str, out: str, checkpoint: str | int | None = None,
                   platforms: str | Sequence[str] | None = None, saved_model: str | None = None) -> dict[str, Any]:
    """:func:`write_export` of checkpoint ``checkpoint`` ("best", "latest", a step, or None for the run's
    ``config.eval_checkpoint``) of the run in ``workdir``: what ``python -m experiments.export`` does.

    Raises:
      ValueError: what :func:`experiments.inference.run.load_run` raises (no such run directory or checkpoint,
        nothing written then), or what :func:`write_export` raises.
    """
    parse_platforms(platforms)  # before the restore, to fail fast
    return write_export(run_lib.load_run(workdir, checkpoint), out, platforms, saved_model)
