# A tiny VGGT for CPU tests and demos: the configuration of the recorded test fixture vggt_tiny.pt with its
# DINOv2-style patch embed (the one AMB3R uses). Inputs are e.g. 56 x 70 (H x W), multiples of 14.
_target_: amb3r.models.VGGT
checkpoint: null
autocast_dtype: bfloat16
autocast_cpu: false
activation_checkpointing: false
frames_chunk_size: 8
num_camera_iterations: 4
aggregator:
  img_size: 56
  patch_size: 14
  embed_dim: 64
  depth: 4
  num_heads: 4
  mlp_ratio: 4.0
  num_register_tokens: 4
  qkv_bias: true
  proj_bias: true
  ffn_bias: true
  # a small DINOv2 ViT with registers; its position embedding (5 x 5 patches) is resampled to the input
  patch_embed:
    img_size: 70
    patch_size: 14
    in_chans: 3
    embed_dim: 64
    depth: 2
    num_heads: 4
    mlp_ratio: 4
    qkv_bias: true
    ffn_bias: true
    proj_bias: true
    drop_path_rate: 0.0
    init_values: 1.0
    ffn_layer: mlp
    block_chunks: 0
    num_register_tokens: 4
    interpolate_antialias: true
    interpolate_offset: 0.0
    qk_norm: false
  aa_order: [frame, global]
  aa_block_size: 1
  qk_norm: true
  rope_freq: 100
  init_values: 0.01
camera_head:
  dim_in: 128
  trunk_depth: 4
  pose_encoding_type: absT_quaR_FoV
  num_heads: 4
  mlp_ratio: 4
  init_values: 0.01
  trans_act: linear
  quat_act: linear
  fl_act: relu
point_head:
  dim_in: 128
  patch_size: 14
  output_dim: 4
  activation: inv_log
  conf_activation: expp1
  features: 32
  out_channels: [16, 32, 64, 64]
  intermediate_layer_idx: [0, 1, 2, 3]
  pos_embed: true
  feature_only: false
  down_ratio: 1
  return_feat: false
depth_head:
  dim_in: 128
  patch_size: 14
  output_dim: 2
  activation: exp
  conf_activation: expp1
  features: 32
  out_channels: [16, 32, 64, 64]
  intermediate_layer_idx: [0, 1, 2, 3]
  pos_embed: true
  feature_only: false
  down_ratio: 1
  return_feat: true
