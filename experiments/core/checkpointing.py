"""Checkpoints: the latest N plus the best by validation loss, with orbax, atomic and exactly resumable.

Layout under the workdir::

    checkpoints/<step>/{state,meta}        latest ``keep`` steps (resume from the newest)
    checkpoints_best/<step>/{state,meta}   the single best-validation-loss step

``state`` is the train state as a pytree of arrays (params, batch_stats, opt_state, step, rng); ``meta``
is JSON: epoch, data-iterator state, early-stopping bookkeeping, position normalisation. Orbax writes each
step into a temporary directory and renames it when complete, so a process killed at any moment leaves
either the previous complete checkpoints or the new one, never a half-written "latest": unfinished
temporary directories are never listed as steps (``latest_step`` ignores them) and are removed at the next
start.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp
from flax import serialization

LATEST_DIR = "checkpoints"
BEST_DIR = "checkpoints_best"


def _is_key(x: Any) -> bool:
    return hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def state_to_tree(state: Any) -> Any:
    """Train state -> nested dict of arrays that orbax stores (typed PRNG keys become raw key data)."""
    tree = serialization.to_state_dict(state)
    return jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)


def tree_to_state(template: Any, tree: Any) -> Any:
    """Inverse of :func:`state_to_tree`: fills ``template`` (a train state) with the restored arrays."""
    template_tree = serialization.to_state_dict(template)

    def rewrap(t, x):
        if _is_key(t):
            return jax.random.wrap_key_data(x, impl=jax.random.key_impl(t))
        return x

    tree = jax.tree.map(rewrap, template_tree, tree)
    return serialization.from_state_dict(template, tree)


def _abstract(tree: Any) -> Any:
    """Shape/dtype/sharding structs of ``tree`` so that restored arrays land where the template lives."""

    def one(x):
        sharding = getattr(x, "sharding", None)
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding)

    return jax.tree.map(one, tree)


class Checkpointer:
    """Latest-N and best-by-validation checkpoints of one run.

    Args:
      workdir: the run's directory, absolute or relative to the current directory (orbax needs absolute
        paths; it is made absolute here, once).
      keep: how many of the latest checkpoints to keep (>= 1).
      asynchronous: write arrays in a background thread (the step's device->host copy is synchronous).
    """

    def __init__(self, workdir: str, keep: int = 3, asynchronous: bool = True):
        if keep < 1:
            raise ValueError(f"checkpoint_keep must be >= 1, got {keep}")
        self.workdir = os.path.abspath(os.fspath(workdir))

        def manager(sub: str, max_to_keep: int) -> ocp.CheckpointManager:
            options = ocp.CheckpointManagerOptions(
                max_to_keep=max_to_keep,
                create=True,
                cleanup_tmp_directories=True,
                enable_async_checkpointing=asynchronous,
            )
            return ocp.CheckpointManager(
                os.path.join(self.workdir, sub), options=options, item_names=("state", "meta")
            )

        self._latest = manager(LATEST_DIR, keep)
        self._best = manager(BEST_DIR, 1)

    def latest_step(self) -> int | None:
        """Newest complete step in ``checkpoints/`` (None if there is none)."""
        return self._latest.latest_step()

    def best_step(self) -> int | None:
        """Step of the best-validation checkpoint (None if there is none)."""
        return self._best.latest_step()

    def all_steps(self) -> list[int]:
        """Complete latest-checkpoint steps, ascending."""
        return sorted(self._latest.all_steps())

    def save(self, step: int, state: Any, meta: dict, best: bool = False) -> None:
        """Saves ``state`` and JSON ``meta`` at ``step`` as a latest checkpoint, and as the best if asked.

        The best copy is written first and completely (synchronously, even for an asynchronous
        checkpointer) before the latest one starts, so a complete latest checkpoint at ``step`` implies a
        complete best one: a run killed at any moment resumes from a latest step whose best is on disk, or
        from an earlier step, in which case it replays ``step`` and writes the best again. (The two orbax
        managers write concurrently otherwise, and a kill could leave the latest step finished and the best
        one a temporary directory that the resumed run, starting after ``step``, would never rewrite.)
        Best steps are rare (validation improvements), so the wait costs little.
        """
        tree = state_to_tree(state)
        args = ocp.args.Composite(state=ocp.args.StandardSave(tree), meta=ocp.args.JsonSave(meta))
        if best and step not in self._best.all_steps():
            self._best.save(step, args=args)
            self._best.wait_until_finished()
        if step not in self._latest.all_steps():
            self._latest.save(step, args=args)

    def restore(self, template: Any, which: str | int = "latest") -> tuple[Any, dict, int] | None:
        """Restores a checkpoint into the structure (and shardings) of ``template``.

        Args:
          template: a train state with the right structure; its arrays' shardings are reused.
          which: "latest", "best" or a step number (looked up among latest then best checkpoints).

        Returns:
          ``(state, meta, step)``, or None when the requested kind has no checkpoint yet.

        Raises:
          ValueError: an unknown ``which``, a step that does not exist, or a checkpoint whose arrays do not
            fit ``template`` (another network), naming the checkpoint's directory.
        """
        if which == "latest":
            manager, step = self._latest, self._latest.latest_step()
        elif which == "best":
            manager, step = self._best, self._best.latest_step()
        else:
            try:
                step = int(which)
            except (TypeError, ValueError):
                raise ValueError(f"checkpoint must be 'best', 'latest' or a step number, got {which!r}") from None
            if step in self._latest.all_steps():
                manager = self._latest
            elif step in self._best.all_steps():
                manager = self._best
            else:
                raise ValueError(
                    f"no checkpoint at step {step} in {self.workdir}: latest steps {self.all_steps()}, "
                    f"best step {self.best_step()}"
                )
        if step is None:
            return None
        abstract = _abstract(state_to_tree(template))
        try:
            restored = manager.restore(
                step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract), meta=ocp.args.JsonRestore())
            )
        except ValueError as err:  # orbax: "Requested shape ... is not compatible with the stored shape ..."
            raise ValueError(
                f"{os.path.join(manager.directory, str(step))}: the checkpoint's arrays do not fit the train "
                f"state it is restored into (a checkpoint of another network, e.g. another model width?): {err}"
            ) from err
        return tree_to_state(template, restored["state"]), dict(restored["meta"]), int(step)

    def wait(self) -> None:
        """Blocks until pending asynchronous writes are complete."""
        self._latest.wait_until_finished()
        self._best.wait_until_finished()

    def close(self) -> None:
        """Waits for pending writes and releases the managers."""
        self.wait()
        self._latest.close()
        self._best.close()
