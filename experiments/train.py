"""``python -m experiments.train --config=configs/kings.py --workdir=DIR [--config.FIELD=VALUE ...]``.

Trains CGA-PoseNet (or a baseline) and leaves checkpoints, TensorBoard events and the run's config in
``--workdir``; rerunning the same command resumes where it stopped. ``--evaluate`` runs
``experiments.evaluate`` on the test split afterwards. Multi-host: add ``--coordinator_address=HOST:PORT
--num_processes=N --process_id=I`` (or ``--distributed`` on a cluster JAX detects by itself).
"""

from __future__ import annotations

import jax
from absl import app, flags, logging

from configs import scenes
from experiments.core import cli
from experiments.evaluation import pipeline
from experiments.core import sharding
from experiments.training import loop

_CONFIG = cli.define_config_file("config", None, "Training config file.", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for checkpoints, logs and results.")
_EVALUATE = flags.DEFINE_bool("evaluate", False, "Evaluate config.eval_checkpoint on the test split afterwards.")
_COORDINATOR = flags.DEFINE_string("coordinator_address", None,
                                   "host:port of process 0 for jax.distributed (multi-host runs only).")
_NUM_PROCESSES = flags.DEFINE_integer("num_processes", None, "Number of processes for jax.distributed.")
_PROCESS_ID = flags.DEFINE_integer("process_id", None, "This process's index for jax.distributed.")
_DISTRIBUTED = flags.DEFINE_bool("distributed", False,
                                 "Call jax.distributed.initialize() with the cluster's auto-detected settings.")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments {argv[1:]}")
    sharding.initialize_distributed(_COORDINATOR.value, _NUM_PROCESSES.value, _PROCESS_ID.value, _DISTRIBUTED.value)
    config = _CONFIG.value
    loop.train_and_evaluate(config, _WORKDIR.value)
    if _EVALUATE.value and jax.process_count() > 1:
        logging.warning("--evaluate skipped in a multi-process run: run experiments.evaluate in one process")
    elif _EVALUATE.value:
        results = pipeline.evaluate(_WORKDIR.value, title=scenes.title(config.dataset))
        print(results["table_markdown"])
    logging.info("done: %s", _WORKDIR.value)


if __name__ == "__main__":
    flags.mark_flags_as_required(["config", "workdir"])
    app.run(main)
