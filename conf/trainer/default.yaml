# Passed straight to lightning.Trainer(**trainer); any Trainer argument can be
# overridden, e.g. trainer.accelerator=gpu trainer.devices=2 trainer.strategy=ddp.
max_epochs: ${model.epochs}   # each model config states the epochs it needs
accelerator: auto
devices: 1
precision: auto          # auto: bf16-mixed on CPUs with native bf16 (AMX/AVX512-BF16) or CUDA, else 32-true
log_every_n_steps: 5
enable_progress_bar: true
enable_model_summary: false
deterministic: false
num_sanity_val_steps: 0
