# Passed to lightning.Trainer(**trainer) (engine/build.py trainer_kwargs); any
# Trainer argument can be overridden. Several devices on one machine:
#   trainer.accelerator=gpu trainer.devices=2 trainer.strategy=ddp_spawn
# The ranks are spawned for training only: the launching process gets rank 0's
# weights, epoch count and best checkpoint back, then evaluates once and writes
# the one metrics.json (tested on 2 CPU ranks: tests/engine/test_scaleout.py).
# model.batch_size is per rank: halve it to keep the single-device effective batch.
max_epochs: ${model.epochs}   # each model config states the epochs it needs
accelerator: auto
devices: 1
strategy: auto           # auto: Lightning's choice; ddp_spawn for several devices (see above)
num_nodes: 1             # machines per run; ddp_spawn runs on one
precision: auto          # auto on a CPU: measured per machine, model and load (engine/train_auto.py; 32-true or bf16-mixed, bf16 only with native bf16); CUDA: bf16-mixed
log_every_n_steps: 5
enable_progress_bar: true
enable_model_summary: false
deterministic: false
num_sanity_val_steps: 0
