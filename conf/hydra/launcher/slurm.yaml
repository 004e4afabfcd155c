# @package hydra.launcher
# SLURM through Hydra's submitit launcher, one job per run:
#   python -m anomalyzoo -m experiment=zoo hydra/launcher=slurm \
#       hydra.launcher.partition=gpu [hydra.launcher.account=...]
# Defaults size one resae run at 128 px: 1 GPU, 8 CPUs (for data.num_workers), 32 GB,
# 2 h. Logs and pickled jobs go to <sweep dir>/.submitit/<job id>/.
# Several GPUs per run: the job stays one task and its ranks are spawned inside it,
#   ... hydra/launcher=slurm hydra.launcher.gpus_per_node=4 \
#       trainer.accelerator=gpu trainer.devices=4 trainer.strategy=ddp_spawn
# The same sweep runs locally, one process per run, with hydra/launcher=submitit_local
# (the plugin's local executor; tested in tests/engine/test_scaleout.py).
# (`hydra/launcher=submitit_slurm` is the plugin's own config, with no resources set.)
defaults:
  - submitit_slurm

timeout_min: 120
gpus_per_node: 1
cpus_per_task: 8
mem_gb: 32
partition: null          # your cluster's GPU partition
array_parallelism: 32    # at most this many runs of a sweep at once
name: anomalyzoo         # SLURM job name
