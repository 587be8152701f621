"""Image retrieval in the trained network's feature space, and the nearest-training-pose oracle.

Sattler et al. (CVPR 2019) showed that absolute pose regressors behave much like image retrieval; these
two references put a trained run beside it:

- **retrieval** (:func:`retrieve_motors`): for each query frame, the ``k`` training frames whose features
  (the backbone output the head reads: global-average-pooled features for the ``"pooled"`` and
  ``"baseline"`` heads, the 1000 logits for the ``"paper"`` head; :func:`make_feature_fn`) are nearest in
  cosine similarity; the prediction is the nearest one's label motor (``k = 1``) or the ``cga.mean`` of
  the ``k`` nearest label motors (equal weights), decoded with ``cga.pose_from_motor``;
- **the oracle** (:func:`nearest_position_oracle`): for each test frame, the training frame nearest in
  position (it knows the answer); its pose error bounds what retrieval of training poses can reach
  (up to the rotation: the nearest by position need not be the nearest in orientation).

Everything in the training target space (normalised positions, ``config.lam``); features are float32.
"""

from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from absl import logging

import cga
from datasets import frames, streams, targets
from experiments.core import sharding


def make_feature_fn(state) -> Callable[[jax.Array], jax.Array]:
    """A jitted ``images (B, S, S, 3) -> features (B, F)`` float32: the output of ``state``'s backbone in
    inference mode (running BatchNorm statistics, the EMA parameters when the run kept them)."""

    def features(images):
        _, captured = state.apply_fn(state.eval_variables, images, train=False,
                                     capture_intermediates=lambda module, method: module.name == "backbone",
                                     mutable=["intermediates"])
        return jnp.asarray(captured["intermediates"]["backbone"]["__call__"][0], jnp.float32)

    return jax.jit(features)


def cosine_neighbours(reference: np.ndarray, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` rows of ``reference`` (N, F) most similar in cosine to each row of ``queries`` (Q, F).

    Returns ``(indices (Q, k) int, similarities (Q, k))``, most similar first; ties go to the lower index.
    A zero feature vector has similarity 0 to everything.
    """
    reference, queries = np.asarray(reference, np.float64), np.asarray(queries, np.float64)
    if reference.ndim != 2 or queries.ndim != 2 or reference.shape[1] != queries.shape[1]:
        raise ValueError(f"features: expected (N, F) and (Q, F), got {reference.shape} and {queries.shape}")
    if not 1 <= k <= len(reference):
        raise ValueError(f"k = {k}: expected 1 <= k <= {len(reference)} (the reference frames)")

    def unit(x):
        norm = np.linalg.norm(x, axis=1, keepdims=True)
        return np.divide(x, norm, out=np.zeros_like(x), where=norm > 0)

    similarity = unit(queries) @ unit(reference).T
    order = np.argsort(-similarity, axis=1, kind="stable")[:, :k]
    return order, np.take_along_axis(similarity, order, axis=1)


def retrieve_motors(reference_motors: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Label motors ``(N, 8)`` of the reference frames and neighbour ``indices`` ``(Q, k)`` -> ``(Q, 8)``:
    the nearest's motor for ``k = 1``, else the ``cga.mean`` of the ``k`` (signs aligned by ``cga.mean``)."""
    chosen = np.asarray(reference_motors, np.float64)[np.asarray(indices)]  # (Q, k, 8)
    if chosen.shape[1] == 1:
        return chosen[:, 0]
    return np.asarray(cga.mean(jnp.asarray(chosen), axis=1).coeffs, np.float64)


def nearest_position_oracle(train_position: np.ndarray, train_orientation: np.ndarray,
                            test_position: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each test position ``(Q, 3)``, the training frame nearest in position (any unit, as long as
    both agree): ``(positions (Q, 3), orientations (Q, 4), indices (Q,))`` of those training frames."""
    train_position = np.asarray(train_position, np.float64)
    test_position = np.asarray(test_position, np.float64)
    d2 = np.sum((test_position[:, None, :] - train_position[None, :, :]) ** 2, axis=-1)
    index = np.argmin(d2, axis=1)
    return train_position[index], np.asarray(train_orientation, np.float64)[index], index


def parse_ks(ks: Sequence[int | str]) -> tuple[int, ...]:
    """``(1, 5)`` from ints or digit strings (the ``--retrieval`` flag); an empty list is retrieval off."""
    out = []
    for k in ks:
        if isinstance(k, str) and not k.strip().isdigit() or int(k) < 1:
            raise ValueError(f"--retrieval: expected positive integers k (neighbours), got {k!r}")
        out.append(int(k))
    return tuple(sorted(set(out)))


def evaluate_retrieval(config, state, normalization, mesh, test: dict, ks: Sequence[int],
                       summarize: Callable[[np.ndarray, np.ndarray, np.ndarray], dict]) -> dict:
    """Retrieval and the oracle for one evaluated split, the entries ``experiments.evaluate`` adds to
    ``results.json``: ``{"retrieval": {"k1": ..., "k5": ...}, "nearest_training_pose_oracle": ...}``.

    Args:
      config, state, normalization, mesh: the run's, as ``experiments.evaluation.pipeline.evaluate`` has them.
      test: the evaluated frames' arrays (``position`` world metres, ``orientation``, and ``features``
        ``(Q, F)`` from :func:`make_feature_fn`), in the order of the split's table.
      ks: neighbour counts (:func:`parse_ks`).
      summarize: ``(name, motors (Q, 8) target space, positions (Q, 3) world m, quaternions (Q, 4)) ->
        {"standard": ..., "paper": ...}`` (the evaluation's own summaries, so that both metrics are computed
        alike; ``name`` is ``"retrieval_k<k>"`` or ``"nearest_training_pose_oracle"``, for its per-frame
        errors).

    The reference frames are every training frame (``datasets.frames.select_frames(config, "train",
    all_sequences=True)``: also the walks a member of an ensemble bagged by walk did not train on, as for
    the map and the mean-pose baseline), centre crop, no augmentation, with their label motors; their
    features are computed here. The oracle searches the same frames.
    """
    train = frames.select_frames(config, "train", all_sequences=True)
    logging.info("retrieval: %d reference frames, every training sequence (%d)", len(train), len(set(train.sequence)))
    features_fn = make_feature_fn(state)
    batches, table = streams.make_eval_dataset(config, "train", normalization, all_sequences=True, num_workers=0)
    parts = []
    for batch in batches:
        out = sharding.to_host(features_fn(sharding.global_batch({"image": batch["image"]}, mesh)["image"]))
        parts.append(np.asarray(out)[np.asarray(batch["mask"]) > 0])
    train_features = np.concatenate(parts)
    train_motors = targets.motor_labels(table.position, table.orientation, float(config.lam), normalization)["motor"]
    results = {"retrieval": {}}
    for k in ks:
        index, _ = cosine_neighbours(train_features, test["features"], k)
        motors = retrieve_motors(train_motors, index)
        t, q = cga.pose_from_motor(jnp.asarray(motors, jnp.float32), float(config.lam))
        summary = summarize(f"retrieval_k{k}", motors, normalization.decode(np.asarray(t, np.float64)),
                            np.asarray(q, np.float64))
        results["retrieval"][f"k{k}"] = {"method": f"nearest {k} training frames in feature space (cosine); "
                                                   + ("their label pose" if k == 1 else "cga.mean of their motors"),
                                         **summary}
    t, q, _ = nearest_position_oracle(train.position, train.orientation, test["position"])
    motors = targets.motor_labels(t, q, float(config.lam), normalization)["motor"]
    results["nearest_training_pose_oracle"] = {"method": "pose of the training frame nearest in position (knows "
                                                         "the ground truth)",
                                                **summarize("nearest_training_pose_oracle", motors, t, q)}
    return results
