"""The machinery every role uses (layer 0): the config's rules (``config_check``), the flags the entry points
share (``cli``), the runtime and the device mesh (``runtime``, ``sharding``), a run directory's files
(``rundir``) and its checkpoints (``checkpointing``)."""
