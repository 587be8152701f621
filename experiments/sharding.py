"""Data parallelism: one mesh axis over every device of every process; batch sharded, state replicated.

Multi-host: each process initialises ``jax.distributed`` (coordinator address, process count and id come
from the absl flags below, or from the cluster environment when left unset), reads its own shard of the
data (``jax.process_index()`` of ``jax.process_count()``), and the per-process batches are assembled into
one global array with :func:`global_batch`.
"""

from __future__ import annotations

from typing import Any, Mapping

import jax
import numpy as np
from absl import flags, logging
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA_AXIS = "data"

_COORDINATOR = flags.DEFINE_string(
    "coordinator_address", None, "host:port of process 0 for jax.distributed (multi-host runs only)."
)
_NUM_PROCESSES = flags.DEFINE_integer("num_processes", None, "Number of processes for jax.distributed.")
_PROCESS_ID = flags.DEFINE_integer("process_id", None, "This process's index for jax.distributed.")
_DISTRIBUTED = flags.DEFINE_bool(
    "distributed", False, "Call jax.distributed.initialize() with the cluster's auto-detected settings."
)

# Keys of a batch that live on the host only (strings, paths) and are never sent to devices.
HOST_ONLY_KEYS = ("image_path",)


def maybe_initialize_distributed() -> None:
    """Initialises ``jax.distributed`` when the flags ask for it (call before any other JAX use).

    On CPU the cross-process collectives use gloo.
    """
    if _COORDINATOR.value is None and not _DISTRIBUTED.value:
        return
    if jax.config.jax_platforms in (None, "", "cpu") or _COORDINATOR.value:
        try:
            jax.config.update("jax_cpu_collectives_implementation", "gloo")
        except (AttributeError, ValueError) as e:  # option absent in some JAX builds
            logging.warning("could not select gloo CPU collectives: %s", e)
    kwargs = {}
    if _COORDINATOR.value is not None:
        kwargs = dict(
            coordinator_address=_COORDINATOR.value,
            num_processes=_NUM_PROCESSES.value,
            process_id=_PROCESS_ID.value,
        )
    jax.distributed.initialize(**kwargs)
    logging.info(
        "jax.distributed: process %d of %d, %d local / %d global devices",
        jax.process_index(), jax.process_count(), jax.local_device_count(), jax.device_count(),
    )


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
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(tree, tiled=True)
