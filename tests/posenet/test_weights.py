"""Keras parity of the Flax Inception v3 and the legacy-HDF5 weight loader, and pretrained weights in a
PoseNet train state."""

from __future__ import annotations

import shutil

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from posenet.inception import InceptionV3
from posenet.keras_layout import inception_v3_graph, keras_layer_order
from posenet.steps import create_train_state
from posenet.weights import WEIGHTS_FILE, WEIGHTS_FILE_NO_TOP, WEIGHTS_URL, load_keras_inception_v3

import keras  # noqa: E402  (tensorflow-cpu with Keras 3 is a project dependency)
from keras.src.legacy.saving import legacy_h5_format  # noqa: E402

SIZE = 139  # >= 75 (Keras' minimum); gives a 3x3 final feature map, so the 3x3 convs mix real pixels
NUM_CLASSES = 10


def _randomise_batchnorm(model, rng):
    """Random BN betas and moving statistics, so that a BN layer loaded in the wrong place shows."""
    for layer in model.layers:
        if isinstance(layer, keras.layers.BatchNormalization):
            beta, mean, var = layer.get_weights()
            layer.set_weights([
                rng.normal(0, 0.1, beta.shape).astype(np.float32),
                rng.normal(0, 0.1, mean.shape).astype(np.float32),
                rng.uniform(0.5, 1.5, var.shape).astype(np.float32),
            ])


def _text(value):
    return value.decode("utf8") if isinstance(value, bytes) else str(value)


def _creation_index(name: str) -> int:
    """Keras numbers same-type layers by creation: ``conv2d`` (0), ``conv2d_1``, ``conv2d_2``, ..."""
    tail = name.rsplit("_", 1)[-1]
    return int(tail) if tail.isdigit() else 0


def _kth_created(names, prefix: str, k: int) -> str:
    """The ``k``-th layer named ``prefix`` or ``prefix_<n>`` in creation order (the numbers of a model
    built after others in the same process start where the earlier model's stopped)."""
    layers = [n for n in names if n == prefix or (n.startswith(prefix + "_") and n[len(prefix) + 1:].isdigit())]
    return sorted(layers, key=_creation_index)[k]


def _write_legacy_h5(model, path):
    with h5py.File(path, "w") as f:
        legacy_h5_format.save_weights_to_hdf5_group(f, model)


@pytest.fixture(scope="module")
def keras_models(tmp_path_factory):
    """Keras InceptionV3 (weights=None, fixed seed) with and without the top, their legacy weight files
    and their outputs on random images."""
    keras.utils.set_random_seed(0)
    rng = np.random.default_rng(0)
    images = rng.uniform(-1, 1, (2, SIZE, SIZE, 3)).astype(np.float32)
    out = {"images": images}
    tmp = tmp_path_factory.mktemp("keras_weights")
    for include_top in (True, False):
        model = keras.applications.InceptionV3(
            include_top=include_top,
            weights=None,
            input_shape=(SIZE, SIZE, 3),
            pooling=None if include_top else "avg",
            classes=NUM_CLASSES,
            classifier_activation=None,
        )
        _randomise_batchnorm(model, rng)
        path = tmp / (WEIGHTS_FILE if include_top else WEIGHTS_FILE_NO_TOP)
        _write_legacy_h5(model, path)
        out[include_top] = {
            "path": path,
            "output": np.asarray(model(images, training=False)),
            "order": [layer.name for layer in model.layers if layer.weights],
        }
        del model
    return out


def _flax_output(variables, images, include_top, conv_impl="xla"):
    model = InceptionV3(include_top=include_top, pooling=None if include_top else "avg", num_classes=NUM_CLASSES,
                        conv_impl=conv_impl)
    return np.asarray(jax.jit(lambda v, x: model.apply(v, x, train=False))(variables, jnp.asarray(images)))


@pytest.mark.slow
@pytest.mark.parametrize("include_top,conv_impl", [(True, "xla"), (False, "xla"), (False, "auto")],
                         ids=["logits", "pooled_features", "pooled_features_matmul_stem"])
def test_flax_inception_matches_keras_with_loaded_weights(keras_models, include_top, conv_impl):
    variables = load_keras_inception_v3(keras_models[include_top]["path"], include_top=include_top,
                                        num_classes=NUM_CLASSES)
    ours = _flax_output(variables, keras_models["images"], include_top, conv_impl)
    ref = keras_models[include_top]["output"]
    assert ours.shape == ref.shape == (2, NUM_CLASSES if include_top else 2048)
    assert np.max(np.abs(ours - ref)) <= 1e-4 * np.max(np.abs(ref))


@pytest.mark.slow
def test_keras_layer_order_is_reproduced_from_the_architecture(keras_models):
    # Keras names the i-th Conv2D of a fresh model conv2d_i (creation order); our ConvBN_i is the same
    # layer, so map Keras' depth-sorted order onto creation indices and compare with ours.
    names = keras_models[True]["order"]
    offset_conv = min(_creation_index(n) for n in names if n.startswith("conv2d"))
    offset_bn = min(_creation_index(n) for n in names if n.startswith("batch_normalization"))
    theirs = []
    for n in names:
        if n.startswith("conv2d"):
            theirs.append(f"ConvBN_{_creation_index(n) - offset_conv}/conv")
        elif n.startswith("batch_normalization"):
            theirs.append(f"ConvBN_{_creation_index(n) - offset_bn}/bn")
        else:
            theirs.append(n)
    nodes, output = inception_v3_graph(include_top=True, num_classes=NUM_CLASSES)
    ours = ["/".join(nodes[i].flax_path) for i in keras_layer_order(nodes, output) if nodes[i].flax_path]
    assert ours == theirs


def _keras2_name(name: str) -> str:
    """Keras 3's layer name -> the one Keras 2.0 gave the same layer: its counters start at 1
    (``conv2d`` -> ``conv2d_1``, ``conv2d_1`` -> ``conv2d_2``; ``input_layer`` -> ``input_1``)."""
    if name == "input_layer":
        return "input_1"
    for prefix in ("conv2d", "batch_normalization", "activation"):
        if name == prefix:
            return f"{prefix}_1"
        tail = name[len(prefix) + 1:]
        if name.startswith(prefix + "_") and tail.isdigit():
            return f"{prefix}_{int(tail) + 1}"
    return name  # mixed0 .. mixed10, max_pooling2d_*, predictions, ...: not compared by the loader


def _rewrite_as_keras2_file(src_path, dst_path):
    """Copy a Keras 3 legacy weight file into the layout Keras 2 wrote, as in the official files (Keras 2.0
    with h5py 2): 1-based layer names, ``<layer>/<weight>:0`` weight names, fixed-length byte-string
    attributes, and ``layer_names`` split into the chunks ``layer_names0``, ``layer_names1`` that Keras
    writes for attributes over HDF5's 64 kB limit."""
    with h5py.File(src_path, "r") as src, h5py.File(dst_path, "w") as dst:
        names = [_text(n) for n in src.attrs["layer_names"]]
        new_names = [_keras2_name(n) for n in names]
        assert len(set(new_names)) == len(new_names)
        half = len(new_names) // 2
        dst.attrs["layer_names0"] = np.array([n.encode("utf8") for n in new_names[:half]])
        dst.attrs["layer_names1"] = np.array([n.encode("utf8") for n in new_names[half:]])
        dst.attrs["backend"] = b"tensorflow"
        dst.attrs["keras_version"] = b"2.0.8"
        for old, new in zip(names, new_names):
            group = dst.create_group(new)
            weight_names = []
            for w in (_text(w) for w in src[old].attrs["weight_names"]):
                short = w.rsplit("/", 1)[-1]
                weight_names.append(f"{new}/{short}:0")
                group.create_dataset(weight_names[-1], data=np.asarray(src[old][w]))
            group.attrs["weight_names"] = np.array([w.encode("utf8") for w in weight_names], dtype="S")


@pytest.mark.slow
def test_keras2_file_layout_loads_the_same_variables(keras_models, tmp_path):
    # The official files come from Keras 2: other layer names (a conv named like one of today's
    # is a different layer), other weight names, byte-string and chunked attributes. Matching by order
    # and shape must load exactly what the Keras 3 file gives.
    for include_top in (True, False):
        path = tmp_path / f"keras2_{include_top}.h5"
        _rewrite_as_keras2_file(keras_models[include_top]["path"], path)
        with h5py.File(path, "r") as f:
            assert "layer_names" not in f.attrs
            first_conv = next(n for n in f if n.startswith("conv2d_"))
            assert f[first_conv].attrs["weight_names"][0] == f"{first_conv}/kernel:0".encode()
        theirs = load_keras_inception_v3(path, include_top=include_top, num_classes=NUM_CLASSES)
        ours = load_keras_inception_v3(keras_models[include_top]["path"], include_top=include_top, num_classes=NUM_CLASSES)
        assert jax.tree_util.tree_structure(theirs) == jax.tree_util.tree_structure(ours)
        for a, b in zip(jax.tree_util.tree_leaves(theirs), jax.tree_util.tree_leaves(ours)):
            np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_loaded_variables_have_the_structure_of_flax_init(keras_models):
    variables = load_keras_inception_v3(keras_models[False]["path"], include_top=False)
    shapes = jax.eval_shape(
        lambda: InceptionV3(include_top=False, pooling="avg").init(
            jax.random.key(0), jnp.zeros((1, 75, 75, 3)), train=False)
    )
    assert jax.tree_util.tree_structure(variables) == jax.tree_util.tree_structure(shapes)
    for a, b in zip(jax.tree_util.tree_leaves(variables), jax.tree_util.tree_leaves(shapes)):
        assert a.shape == b.shape and a.dtype == np.float32


def test_missing_file_error_names_file_location_and_url(tmp_path):
    with pytest.raises(FileNotFoundError) as err:
        load_keras_inception_v3(tmp_path, include_top=True)
    message = str(err.value)
    assert WEIGHTS_FILE in message and str(tmp_path) in message and WEIGHTS_URL in message


def test_default_location_is_the_keras_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("KERAS_HOME", str(tmp_path))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    with pytest.raises(FileNotFoundError) as err:
        load_keras_inception_v3("imagenet", include_top=False)
    assert str(tmp_path / "models" / WEIGHTS_FILE_NO_TOP) in str(err.value)
    assert str(tmp_path / "home" / ".keras" / "models" / WEIGHTS_FILE_NO_TOP) in str(err.value)


@pytest.mark.slow
def test_file_without_top_rejected_for_model_with_top(keras_models):
    with pytest.raises(ValueError, match="lack the classifier"):
        load_keras_inception_v3(keras_models[False]["path"], include_top=True)


@pytest.mark.slow
def test_wrong_shape_is_reported_with_layer_and_expectation(keras_models, tmp_path):
    bad = tmp_path / "bad.h5"
    with h5py.File(keras_models[False]["path"], "r") as src, h5py.File(bad, "w") as dst:
        for key, value in src.attrs.items():
            dst.attrs[key] = value
        for name in src:
            src.copy(src[name], dst, name)
        # Swap the kernel of the first conv layer for one with too many output channels.
        names = [_text(n) for n in src.attrs["layer_names"]]
        first = [n for n in names if len(dst[n].attrs["weight_names"])][0]
        weight = _text(dst[first].attrs["weight_names"][0])
        del dst[first][weight]
        dst[first].create_dataset(weight, data=np.zeros((3, 3, 3, 33), np.float32))
    with pytest.raises(ValueError, match=r"layer #0 .*\(3, 3, 3, 33\).*\(3, 3, 3, 32\)"):
        load_keras_inception_v3(bad, include_top=False)


def test_non_legacy_file_is_rejected(tmp_path):
    path = tmp_path / "new_format.weights.h5"
    with h5py.File(path, "w") as f:
        f.create_group("layers")
    with pytest.raises(ValueError, match="not a legacy Keras HDF5 weight file"):
        load_keras_inception_v3(path, include_top=True)


# ConvBN_50 (mixed6's first branch) has a (1, 1, 768, 192) kernel, as eleven other layers have, and 192
# BatchNorm channels, as many more: only the layer order, not the shape check, can put them in place.
MARKED = 50


def _weight(group, kind: str) -> str:
    return next(w for w in (_text(w) for w in group.attrs["weight_names"]) if kind in w.rsplit("/", 1)[-1])


def _leaves_holding(tree, value):
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return [jax.tree_util.keystr(p) for p, leaf in flat if leaf.shape == value.shape and np.array_equal(leaf, value)]


@pytest.mark.slow
def test_pretrained_weights_land_in_their_backbone_leaves_and_the_head_stays_random(
    keras_models, tmp_path, make_config
):
    # A copy of the Keras file with distinctive values in ConvBN_50's kernel and moving mean, found by
    # Keras' own layer names (numbered in creation order, which is ConvBN_i's numbering).
    path = tmp_path / WEIGHTS_FILE
    shutil.copy(keras_models[True]["path"], path)
    with h5py.File(path, "r+") as f:
        names = [_text(n) for n in f.attrs["layer_names"]]
        conv, bn = f[_kth_created(names, "conv2d", MARKED)], f[_kth_created(names, "batch_normalization", MARKED)]
        kernel_ds, mean_ds = conv[_weight(conv, "kernel")], bn[_weight(bn, "moving_mean")]
        assert kernel_ds.shape == (1, 1, 768, 192) and mean_ds.shape == (192,)
        kernel = (5.0 + np.arange(768 * 192, dtype=np.float32) / 1024).reshape(kernel_ds.shape)
        mean = 1000.0 + np.arange(192, dtype=np.float32)
        kernel_ds[...], mean_ds[...] = kernel, mean
        classifier = np.asarray(f["predictions"][_weight(f["predictions"], "kernel")])

    config = make_config(head="paper", width=1.0, num_classes=NUM_CLASSES)
    config.model.pretrained_weights = str(path)
    state = create_train_state(jax.random.key(0), config, (1, 75, 75, 3))
    assert _leaves_holding(state.variables, kernel) == [f"['params']['backbone']['ConvBN_{MARKED}']['conv']['kernel']"]
    assert _leaves_holding(state.variables, mean) == [f"['batch_stats']['backbone']['ConvBN_{MARKED}']['bn']['mean']"]
    np.testing.assert_array_equal(state.params["backbone"]["predictions"]["kernel"], classifier)
    # Every other backbone variable is the file's too.
    loaded = load_keras_inception_v3(path, include_top=True, num_classes=NUM_CLASSES)
    for collection in ("params", "batch_stats"):
        ours, theirs = state.variables[collection]["backbone"], loaded[collection]
        assert jax.tree_util.tree_structure(ours) == jax.tree_util.tree_structure(theirs)
        for a, b in zip(jax.tree_util.tree_leaves(ours), jax.tree_util.tree_leaves(theirs)):
            np.testing.assert_array_equal(a, b)

    # The head (hidden, motor) is the random initialisation that the same seed gives without weights.
    config.model.pretrained_weights = ""
    fresh = create_train_state(jax.random.key(0), config, (1, 75, 75, 3))
    head = {k: v for k, v in state.params.items() if k != "backbone"}
    assert set(head) == {"hidden", "motor"}
    for a, b in zip(jax.tree_util.tree_leaves(head), jax.tree_util.tree_leaves({k: fresh.params[k] for k in head})):
        np.testing.assert_array_equal(a, b)
    assert float(jnp.std(head["hidden"]["kernel"])) > 0
    assert not np.array_equal(fresh.params["backbone"][f"ConvBN_{MARKED}"]["conv"]["kernel"], kernel)
