"""``experiments.export``: the exported inference function runs in a process that has only jax and numpy
(or only TensorFlow and numpy, for the SavedModel), at batch sizes other than any used before, and gives
the trained run's own predictions (``Run.predict``); its JSON describes it (tiny scene)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO, subprocess_env
from experiments.inference import exporter
from experiments.inference import run as run_lib
from experiments.core import rundir

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("tiny_scene")]  # uses the trained tiny run

PROJECT = ("cga", "posenet", "datasets", "experiments")
BATCHES = {"three": slice(0, 3), "five": slice(3, 8)}  # symbolic batch: sizes the export never saw

# Child: argv = inputs.npz results.npz FILE...; runs the first exported file on each batch of inputs.npz,
# the others on the first batch.
JAX_CHILD = """
import sys
import jax
import numpy as np
inputs, results, *files = sys.argv[1:]
batches = dict(np.load(inputs))
out = {}
for i, path in enumerate(files):
    with open(path, "rb") as f:
        exported = jax.export.deserialize(bytearray(f.read()))
    for key, images in list(batches.items())[: None if i == 0 else 1]:
        for name, value in exported.call(images).items():
            out[f"{i}-{key}-{name}"] = np.asarray(value)
loaded = sorted(m for m in PROJECT if m in sys.modules)
assert not loaded, loaded
np.savez(results, **out)
"""

# Child: argv = inputs.npz results.npz SAVED_MODEL_DIR; runs its serving signature on each batch.
TF_CHILD = """
import sys
import numpy as np
import tensorflow as tf
inputs, results, directory = sys.argv[1:]
batches = dict(np.load(inputs))
serve = tf.saved_model.load(directory).signatures["serving_default"]
out = {}
for key, images in batches.items():
    for name, value in serve(images=tf.constant(images)).items():
        out[f"0-{key}-{name}"] = value.numpy()
loaded = sorted(m for m in PROJECT if m in sys.modules)
assert not loaded, loaded
np.savez(results, **out)
"""


def _run_alone(code: str, args: list[str], cwd) -> dict[str, np.ndarray]:
    """Runs ``code`` in a fresh Python outside the repository (no PYTHONPATH); returns its results.npz.
    JAX compiles with fewer optimisations there (as the tiny config trains), to save time."""
    env = {k: v for k, v in subprocess_env(JAX_DISABLE_MOST_OPTIMIZATIONS="1").items() if k != "PYTHONPATH"}
    code = f"PROJECT = {PROJECT!r}\n" + code
    proc = subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=180)
    assert proc.returncode == 0, proc.stderr[-4000:]
    with np.load(args[1]) as data:
        return dict(data)


def _assert_predicts_like(results: dict, index: int, want: dict, batches=tuple(BATCHES)) -> None:
    """``results`` of exported file ``index`` on ``batches`` equal ``want`` (``Run.predict`` of all 8)."""
    for key in batches:
        rows = BATCHES[key]
        for name in exporter.OUTPUT_SIZES:
            got = results[f"{index}-{key}-{name}"]
            assert got.shape == want[name][rows].shape and got.dtype == np.float32, (key, name, got.shape)
            # Positions decode small, untrained motors: float32 rounding of a few 1e-6 m at ~10 m.
            np.testing.assert_allclose(got, want[name][rows], rtol=1e-5, atol=1e-5, err_msg=f"{key} {name}")


@pytest.fixture(scope="module")
def exported(uninterrupted, tmp_path_factory):
    """The run exported twice: in-process (best checkpoint, for cpu and cuda) and by the CLI in a
    subprocess (latest checkpoint, this backend, an --out in missing directories, a SavedModel).
    ``{"inproc", "cli", "saved_model", "inputs", "best", "latest", "steps", "root"}``: files, the prepared
    images (``inputs.npz``), each checkpoint's ``Run.predict`` of them and its step."""
    root = tmp_path_factory.mktemp("export")
    paths = {"inproc": str(root / "inproc" / "model.jaxexport"), "cli": str(root / "a" / "b" / "model.jaxexport"),
             "saved_model": str(root / "saved_model")}
    cli = subprocess.Popen(
        [sys.executable, "-m", "experiments.export", f"--workdir={uninterrupted}", f"--out={paths['cli']}",
         "--checkpoint=latest", f"--saved_model={paths['saved_model']}"],
        cwd=REPO, env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        best = run_lib.load_run(uninterrupted, "best", batch_size=8)
        exporter.write_export(best, paths["inproc"], platforms="cpu,cuda")
        rng = np.random.default_rng(7)
        photos = [rng.integers(0, 256, (90 + 5 * k, 120 - 3 * k, 3), dtype=np.uint8) for k in range(8)]
        prepared = best.prepare(photos)
        inputs = str(root / "inputs.npz")
        np.savez(inputs, **{key: prepared[rows] for key, rows in BATCHES.items()})
        latest = run_lib.load_run(uninterrupted, "latest", batch_size=8)
        want = {"best": best.predict(prepared), "latest": latest.predict(prepared),
                "steps": {"best": best.step, "latest": latest.step}}
        _, stderr = cli.communicate(timeout=180)
    finally:
        if cli.poll() is None:
            cli.kill()
            cli.wait()
    assert cli.returncode == 0, stderr[-4000:]
    return {**paths, **want, "inputs": inputs, "root": root}


def test_exported_file_runs_with_jax_alone_and_predicts_as_the_run(exported):
    results = _run_alone(JAX_CHILD, [exported["inputs"], str(exported["root"] / "jax.npz"), exported["inproc"],
                                     exported["cli"]], exported["root"])
    _assert_predicts_like(results, 0, exported["best"])
    _assert_predicts_like(results, 1, exported["latest"], ["three"])
    assert np.all(results["0-three-quaternion"][:, 0] >= 0)


def test_saved_model_runs_with_tensorflow_alone_and_predicts_as_the_run(exported):
    results = _run_alone(TF_CHILD, [exported["inputs"], str(exported["root"] / "tf.npz"), exported["saved_model"]],
                         exported["root"])
    _assert_predicts_like(results, 0, exported["latest"])


def test_metadata_names_the_inputs_outputs_checkpoint_and_normalisation(exported, uninterrupted):
    config = rundir.read_config(uninterrupted)
    with open(os.path.join(uninterrupted, rundir.NORMALIZATION_FILE)) as f:
        normalization = json.load(f)
    with open(os.path.join(uninterrupted, rundir.INPUT_FORMAT_FILE)) as f:
        input_format = json.load(f)
    for name, kind, platforms in [("inproc", "best", ["cpu", "cuda"]), ("cli", "latest", ["cpu"])]:
        with open(exported[name] + ".json") as f:
            meta = json.load(f)
        assert meta["file"] == "model.jaxexport" and meta["platforms"] == platforms
        assert meta["checkpoint"] == {"kind": kind, "step": exported["steps"][kind]} and meta["dataset"] == config.dataset
        assert meta["image_size"] == config.image_size == 75 and meta["lam"] == config.lam == 10.0
        assert meta["input"]["shape"] == ["b", 75, 75, 3] and meta["input"]["dtype"] == "float32"
        assert {k: v["shape"] for k, v in meta["outputs"].items()} == {
            "motor": ["b", 8], "position": ["b", 3], "quaternion": ["b", 4]}
        assert meta["position_normalization"] == normalization
        assert meta["preprocessing"] == config.preprocessing == "inception"
        assert meta["input_format"] == input_format
        text = " ".join(meta["preparation"])
        assert f"shorter side is {input_format['short_side']} px" in text and "[-1, 1]" in text
        assert meta["conventions"]["motor_order"] == ["1", "e12", "e13", "e14", "e23", "e24", "e34", "e1234"]
        assert meta["conv_impl"]["config"] == config.model.conv_impl
    assert meta["saved_model"]["path"] == exported["saved_model"]


def test_a_missing_run_or_checkpoint_raises_what_load_run_raises(uninterrupted, tmp_path):
    out = tmp_path / "model.jaxexport"
    for workdir, checkpoint in [(str(tmp_path / "no_run"), None), (uninterrupted, 999)]:
        with pytest.raises(ValueError) as expected:
            run_lib.load_run(workdir, checkpoint)
        with pytest.raises(ValueError) as got:
            exporter.export_workdir(workdir, str(out), checkpoint)
        assert str(got.value) == str(expected.value)
    with pytest.raises(ValueError, match="--platforms"):
        exporter.export_workdir(uninterrupted, str(out), platforms="cpu,gpu")
    assert not out.exists()
