# Train the AMB3R back-end with the VGGT front-end frozen (the paper's main training stage).
# Loss (docs/reference.md Training §5): 5 * L_camera + L_depth + L_pointmap on ROE-aligned predictions.
_target_: amb3r.training.BackendModule
name: backend
# checkpoint selection: val/loss, or val/loss_relative_avg (the reference's checkpoint-best: the mean relative
# change of the median-normalised depth and point L1 and of the camera loss over the front-end; lower is better)
monitor: val/loss
monitor_mode: min
loss:
  # "w/o scale align" ablation: scale_align=false
  scale_align: true
  camera_weight: 5.0
  depth_weight: 1.0
  pointmap_weight: 1.0
  gradient_weight: 1.0
  camera_gamma: 0.6
  conf_alpha: 0.2
  valid_range: 0.98
  align_resolution: 64
optimizer:
  # reference defaults: lr = min_lr = 1e-6 (constant after a 1-epoch linear warm-up)
  lr: 1.0e-6
  min_lr: 1.0e-6
  weight_decay: 0.05
  betas: [0.9, 0.95]
  warmup_epochs: 1
  # the zero convs and their gates learn at lr x this (1: one lr for all, the reference)
  injection_lr_scale: 1.0
# the frozen aggregator in bfloat16 on GPUs (the reference); null keeps float32
frontend_precision: bf16
# back-end passes per step (the released model: 1)
iters: 1
log_frontend_loss: true
# VGGT weights for the frozen front-end (VGGT-1B's VGGT.pt or a task=frontend export); referenced by the
# run's checkpoints, not copied. null: whatever the model config loads (model.frontend.checkpoint)
frontend_checkpoint: null
# the point map the back-end voxelises: prediction (the model) or ground_truth (an oracle diagnostic, the
# batch's normalised ground-truth points where valid: the back-end's upper bound, docs/ablations.md)
backend_input: prediction
