# @package _global_
# The embedded demo (`make demo`, src/amb3r/cli/demo.py): the tiny AMB3R on procedural synthetic scenes,
# on the CPU, with no downloads. The demo runs three stages with this experiment:
#   amb3r-train experiment=demo task=frontend
#   amb3r-train experiment=demo task=backend task.frontend_checkpoint=<frontend run>/export/frontend.safetensors
#   amb3r-train experiment=demo task=scale_head task.checkpoint=<backend run>/export/amb3r.pt
defaults:
  - override /model: amb3r_tiny
  - override /data: synthetic
  - override /trainer: cpu
  - override /logger: csv
  - override /callbacks: default

run_name: demo_${task.name}

model:
  frontend:
    autocast_dtype: null
    frames_chunk_size: null
  backend:
    # trained from scratch here: interpolate from the voxels at their true coordinates (the released
    # checkpoint's v1 compares points with bbox-relative voxel coordinates)
    interp_v2: true

data:
  samples_per_epoch: 64
  val_samples: 8
  batch_size: 2
  num_workers: 0
  views: [3, 4]
  resolutions: [[56, 42]]
  val_views: 4
  val_resolution: [56, 42]
  shuffle_buffer: 4

trainer:
  max_epochs: 4
  accumulate_grad_batches: 1
  log_every_n_steps: 4
  num_sanity_val_steps: 0
  enable_model_summary: false

callbacks:
  progress_bar:
    refresh_rate: 8

task:
  optimizer:
    lr: 1.0e-3
    min_lr: 1.0e-5
    weight_decay: 0.01
    warmup_epochs: 0.25
