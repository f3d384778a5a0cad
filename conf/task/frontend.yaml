# Train a VGGT-architecture front-end from scratch with VGGT's losses (small domains, no downloads).
# With model=amb3r / amb3r_tiny the AMB3R's front-end is trained; its export loads with
# task.frontend_checkpoint=<run>/export/frontend.safetensors in task=backend.
_target_: amb3r.training.FrontendModule
name: frontend
monitor: val/loss
monitor_mode: min
loss:
  # VGGT supervises the raw prediction in the normalised GT frame (no ROE alignment)
  scale_align: false
  camera_weight: 5.0
  depth_weight: 1.0
  pointmap_weight: 1.0
  gradient_weight: 1.0
optimizer:
  lr: 2.0e-4
  min_lr: 1.0e-6
  weight_decay: 0.05
  betas: [0.9, 0.95]
  warmup_epochs: 1
# VGGT weights to start from (fine-tuning); null: from scratch
checkpoint: null
# all: the whole front-end; heads: only the camera / depth / point heads (the aggregator frozen)
trainable: all
