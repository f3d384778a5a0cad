# VGGT-1B front-end (facebook/VGGT-1B); the part dicts take the reference constructors' argument names.
# Load weights with `checkpoint=/path/to/model.safetensors` (or .pt), or hf://facebook/VGGT-1B online;
# the tracking head's keys are skipped by name, an AMB3R checkpoint's front_end.model.* part is used.
_target_: amb3r.models.VGGT
checkpoint: null
# the aggregator runs under CUDA autocast in this dtype (null: float32); the heads always run in float32
autocast_dtype: bfloat16
# the same on the CPU (false: float32, bit-identical to the official model); pays only with native bf16
# (AVX-512 BF16 / AMX): README, Performance
autocast_cpu: false
# recompute transformer blocks in the backward pass (training only)
activation_checkpointing: false
# the DPT heads process this many frames at a time, so their memory grows linearly with S
frames_chunk_size: 8
num_camera_iterations: 4
aggregator:
  img_size: 518
  patch_size: 14
  embed_dim: 1024
  depth: 24
  num_heads: 16
  mlp_ratio: 4.0
  num_register_tokens: 4
  qkv_bias: true
  proj_bias: true
  ffn_bias: true
  patch_embed: dinov2_vitl14_reg
  aa_order: [frame, global]
  aa_block_size: 1
  qk_norm: true
  rope_freq: 100
  init_values: 0.01
camera_head:
  dim_in: 2048
  trunk_depth: 4
  pose_encoding_type: absT_quaR_FoV
  num_heads: 16
  mlp_ratio: 4
  init_values: 0.01
  trans_act: linear
  quat_act: linear
  fl_act: relu
point_head:
  dim_in: 2048
  patch_size: 14
  output_dim: 4
  activation: inv_log
  conf_activation: expp1
  features: 256
  out_channels: [256, 512, 1024, 1024]
  intermediate_layer_idx: [4, 11, 17, 23]
  pos_embed: true
  feature_only: false
  down_ratio: 1
  return_feat: false
depth_head:
  dim_in: 2048
  patch_size: 14
  output_dim: 2
  activation: exp
  conf_activation: expp1
  features: 256
  out_channels: [256, 512, 1024, 1024]
  intermediate_layer_idx: [4, 11, 17, 23]
  pos_embed: true
  feature_only: false
  down_ratio: 1
  # the 128-channel fused map (depth_feat) feeds the metric scale head
  return_feat: true
