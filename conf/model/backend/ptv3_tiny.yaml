# A tiny PTv3 back-end matching model/frontend/vggt_tiny (embed_dim 64, 4 block pairs), for CPU tests.
# Its "BN" layers are GroupNorm(32) over each point's channels: 128 channels (4 per group, as the released
# model's first stages) keep the features input-dependent; with 32 every point normalises to the bias.
defaults:
  - ptv3
  - _self_
in_dim: 192           # 64 + 128
out_dim: 32
token_dim: 64
depth: 8
voxel_size: 0.05
ptv3:
  in_channels: 32
  enc_depths: [1, 1, 1, 1, 1]
  enc_channels: [128, 128, 128, 128, 128]
  enc_num_head: [4, 4, 4, 4, 4]
  enc_patch_size: [16, 16, 16, 16, 16]
  dec_depths: [1, 1, 1, 1]
  dec_channels: [128, 128, 128, 128]
  dec_num_head: [4, 4, 4, 4]
  dec_patch_size: [16, 16, 16, 16]
  drop_path: 0.0
