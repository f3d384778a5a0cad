# Sparse-voxel Point Transformer V3 back-end of the released AMB3R (docs/reference.md Model §4).
_target_: amb3r.models.backend.BackEnd
in_dim: 3072          # front-end encoder (1024) + last decoder layer (2048) patch tokens
out_dim: 1024         # aligner output = PTv3 input width
token_dim: 1024       # front-end token width: DownBlock / zero-conv output
k_neighbors: 16       # voxels per point in the inverse-squared-distance interpolation
depth: 48             # one zero conv + gate before each of the 24 frame and 24 global blocks
voxel_size: 0.01      # in the front-end's normalised space
interp_v2: false      # the released checkpoint uses v1 (voxel coordinates without the bbox offset)
zero_conv: true       # false: residual injections ("w/o zero conv" ablation)
patch_size: 14
point_grid_factor: 2  # points per patch side (2: the released H/7 x W/7 grid; 4, 8: denser, same parameters)
chunk_size: 50000     # points per KNN chunk
coord_frequencies: 0  # released: 0. F > 0: Fourier features of each point's position join its feature (ablation)
downblock_conv_impl: auto  # auto: Winograd F(4x4,3x3) in CPU fp32 inference (>= 256 channels) | direct
ptv3:
  in_channels: 1024
  order: [z, z-trans, hilbert, hilbert-trans]
  stride: [2, 2, 2, 2]
  enc_depths: [2, 2, 2, 6, 2]
  enc_channels: [128, 128, 128, 256, 512]
  enc_num_head: [2, 4, 8, 16, 32]
  enc_patch_size: [64, 64, 64, 64, 64]
  dec_depths: [2, 2, 2, 2]
  dec_channels: [1024, 256, 128, 256]
  dec_num_head: [32, 8, 8, 16]
  dec_patch_size: [64, 64, 64, 64]
  mlp_ratio: 4
  qkv_bias: true
  qk_scale: null
  attn_drop: 0.0
  proj_drop: 0.0
  drop_path: 0.3
  pre_norm: true
  shuffle_orders: true   # at training; inference keeps the orders unless shuffle_seed is set
  enable_flash: true     # the reference's flash window grouping (computed by SDPA without flash-attn)
  # implementation switches (same numbers): sdpa | flash | auto ; torch | spconv
  attn_impl: auto
  sparse_conv_impl: torch
  shuffle_seed: null
