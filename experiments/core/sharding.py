"""Data parallelism: one mesh axis over every device of every process; batch sharded, state replicated.

Multi-host: each process initialises ``jax.distributed`` (:func:`initialize_distributed`, with the
coordinator address, process count and id its entry point's flags give, or from the cluster environment),
reads its own shard of the data (``jax.process_index()`` of ``jax.process_count()``), and the per-process
batches are assembled into one global array with :func:`global_batch`.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import jax
import numpy as np
from absl import logging
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA_AXIS = "data"

# Keys of a batch that live on the host only (strings, paths) and are never sent to devices.
HOST_ONLY_KEYS = ("image_path",)


def initialize_distributed(coordinator_address: str | None = None, num_processes: int | None = None,
                           process_id: int | None = None, auto_detect: bool = False) -> None:
    """Initialises ``jax.distributed`` (call before any other JAX use); a no-op for a single process.

    Args:
      coordinator_address: ``host:port`` of process 0; None with ``auto_detect=False``: single process.
      num_processes, process_id: this run's process count and this process's index.
      auto_detect: call ``jax.distributed.initialize()`` with the settings JAX detects on a cluster.

    On CPU the cross-process collectives use gloo.
    """
    if coordinator_address is None and not auto_detect:
        return
    if jax.config.jax_platforms in (None, "", "cpu") or coordinator_address:
        try:
            jax.config.update("jax_cpu_collectives_implementation", "gloo")
        except (AttributeError, ValueError) as e:  # option absent in some JAX builds
            logging.warning("could not select gloo CPU collectives: %s", e)
    kwargs = {}
    if coordinator_address is not None:
        kwargs = dict(coordinator_address=coordinator_address, num_processes=num_processes, process_id=process_id)
    jax.distributed.initialize(**kwargs)
    logging.info(
        "jax.distributed: process %d of %d, %d local / %d global devices",
        jax.process_index(), jax.process_count(), jax.local_device_count(), jax.device_count(),
    )


def in_process_order(fn: Callable[[], Any]) -> Any:
    """Runs ``fn`` on process 0 first and then on the others (e.g. preparing a dataset, so that no two
    processes write it at once); returns its result."""
    if jax.process_count() == 1:
        return fn()
    result = fn() if jax.process_index() == 0 else None
    multihost_utils.sync_global_devices("experiments.core.sharding.in_process_order")
    return fn() if jax.process_index() != 0 else result


def make_mesh() -> Mesh:
    """A 1-D mesh named ``data`` over all devices of all processes."""
    return Mesh(np.asarray(jax.devices()), (DATA_AXIS,))


def replicated(mesh: Mesh) -> NamedSharding:
    """Sharding that keeps a full copy on every device (the train state)."""
    return NamedSharding(mesh, PartitionSpec())


def batch_sharded(mesh: Mesh) -> NamedSharding:
    """Sharding that splits the leading (batch) axis over the ``data`` axis."""
    return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def check_batch_size(global_batch: int, what: str = "batch_size") -> int:
    """Returns the per-process batch; raises ValueError unless the global batch divides evenly."""
    n_dev, n_proc = jax.device_count(), jax.process_count()
    if global_batch % n_dev:
        raise ValueError(f"config.{what}={global_batch} must be a multiple of the device count {n_dev}")
    return global_batch // n_proc


def global_batch(batch: Mapping[str, Any], mesh: Mesh) -> dict[str, jax.Array]:
    """Per-process numpy batch (leading axis = per-process batch) -> global arrays sharded over ``data``.

    Host-only keys (``HOST_ONLY_KEYS``) are dropped from the result.
    """
    sharding = batch_sharded(mesh)
    out = {}
    for key, value in batch.items():
        if key in HOST_ONLY_KEYS:
            continue
        value = np.asarray(value)
        out[key] = jax.make_array_from_process_local_data(sharding, value)
    return out


def to_host(tree: Any) -> Any:
    """Fetches (possibly multi-process sharded) arrays to full numpy arrays on every process."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    return multihost_utils.process_allgather(tree, tiled=True)
