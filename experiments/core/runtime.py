"""Process-wide settings an entry point applies once, before it builds anything: logging and JAX.

``configure(config)``: the persistent compilation cache (``config.compilation_cache_dir``), fewer XLA
optimisations for short runs (``config.disable_most_optimizations``), glibc keeping freed memory
(``config.keep_freed_host_memory``, :func:`posenet.cpu.host_memory.keep_freed_memory`), and orbax's per-save
INFO messages kept out of the run's log. Idempotent.
"""

from __future__ import annotations

import logging as pylogging
import os

import jax
import ml_collections

from posenet.cpu import host_memory


class _DropOrbaxInfo(pylogging.Filter):
    """Keeps orbax's per-save INFO chatter out of the run's log (warnings and errors still pass)."""

    def filter(self, record: pylogging.LogRecord) -> bool:
        return record.levelno >= pylogging.WARNING or "orbax" not in record.pathname


def configure_logging() -> None:
    """Installs :class:`_DropOrbaxInfo` on the absl logger (once)."""
    logger = pylogging.getLogger("absl")
    if not any(isinstance(f, _DropOrbaxInfo) for f in logger.filters):
        logger.addFilter(_DropOrbaxInfo())


def configure_jax(config: ml_collections.ConfigDict) -> None:
    """Applies the config's compilation and host-memory settings to this process."""
    if config.keep_freed_host_memory:
        host_memory.keep_freed_memory()
    if config.compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", os.path.expanduser(config.compilation_cache_dir))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    if config.disable_most_optimizations:
        jax.config.update("jax_disable_most_optimizations", True)


def configure(config: ml_collections.ConfigDict) -> None:
    """:func:`configure_jax` and :func:`configure_logging`."""
    configure_jax(config)
    configure_logging()
