"""The AMB3R back-end (docs/reference.md Model §4): front-end tokens + point map → sparse voxels → PTv3 →
per-point features → patch-grid feature map → zero-conv injections into the second decode.

Parameter names equal the released checkpoint's ``backend.*`` keys: ``gate_scale``, ``interp_v2``
(persistent bool buffer), ``aligner``, ``point_transformer``, ``downsample``, ``zero_conv``,
``zero_conv_layers.{i}``, ``gate_scales.{i}``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from amb3r.errors import InputError
from amb3r.models.backend.ptv3 import GELU, PointTransformerV3
from amb3r.models.backend.voxel import knn_interpolate, voxelize
from amb3r.models.backend.winograd import transform_weight, winograd_conv3x3


class ZeroConvBlock(nn.Module):
    """1×1 conv → GELU → 1×1 conv whose weight and bias start at zero (ControlNet-style).

    With ``zero_init=False`` the second conv keeps its default init and the input is added back
    (the "w/o zero conv" ablation; needs in == out channels).
    """

    def __init__(self, in_channels: int = 1024, mid_channels: int = 1024, out_channels: int = 1024,
                 zero_init: bool = True):  # fmt: skip
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, mid_channels, kernel_size=1)
        self.act = GELU()
        self.conv2 = nn.Conv2d(mid_channels, out_channels, kernel_size=1)
        self.zero_init = zero_init
        if zero_init:
            nn.init.zeros_(self.conv2.weight)
            nn.init.zeros_(self.conv2.bias)
        elif in_channels != out_channels:
            raise InputError("ZeroConvBlock: the residual variant needs in_channels == out_channels")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C_in, h, w) -> (N, C_out, h, w)."""
        y = self.conv2(self.act(self.conv1(x)))
        return y if self.zero_init else y + x


class DownBlock(nn.Module):
    """Point grid (Hs, Ws) → patch grid (Hs/f, Ws/f): four 3×3 convs, each followed by ReLU then
    GroupNorm(32). Names ``net.{0,2,3,5,6,8,9,11}``.

    Args:
        factor: points per patch side ``f`` (2, the released model: the third conv has stride 2; 4: the
            second and third; 8: the last three). The parameters are the same for every factor.
        conv_impl: ``"auto"``: the stride-1 convs as Winograd F(4×4, 3×3) (:mod:`.winograd`, 2.25× fewer
            multiplications) on the CPU in float32 (no autocast) when no gradient is needed and the convs
            are wide (≥ :attr:`WINOGRAD_MIN_CHANNELS`), the direct conv otherwise (training, CUDA, bf16,
            tiny models); ``"direct"``: always the direct conv (oneDNN / cuDNN).
    """

    CONV_IMPLS = ("auto", "direct")
    STRIDES = {2: (1, 1, 2, 1), 4: (1, 2, 2, 1), 8: (1, 2, 2, 2)}
    WINOGRAD_MIN_CHANNELS = 256  # below, the tile transforms cost more than the products save

    def __init__(self, in_channels: int = 1024, mid_channels: int = 1024, out_channels: int = 1024,
                 conv_impl: str = "auto", factor: int = 2):  # fmt: skip
        super().__init__()
        if conv_impl not in self.CONV_IMPLS:
            raise InputError(f"DownBlock conv_impl must be one of {self.CONV_IMPLS}, got {conv_impl!r}")
        if factor not in self.STRIDES:
            raise InputError(f"DownBlock factor (points per patch side) must be one of {list(self.STRIDES)}, "
                             f"got {factor!r}")  # fmt: skip
        self.conv_impl, self.factor = conv_impl, factor
        s0, s1, s2, s3 = self.STRIDES[factor]

        def unit(cin: int, cout: int, stride: int) -> list[nn.Module]:
            return [nn.Conv2d(cin, cout, 3, stride=stride, padding=1), nn.ReLU(), nn.GroupNorm(32, cout)]

        self.net = nn.Sequential(
            *unit(in_channels, mid_channels, s0),
            *unit(mid_channels, mid_channels, s1),
            *unit(mid_channels, out_channels, s2),
            *unit(out_channels, out_channels, s3),
        )

    def _use_winograd(self, x: torch.Tensor) -> bool:
        if self.conv_impl == "direct" or x.device.type != "cpu" or x.dtype != torch.float32:
            return False
        if torch.is_autocast_enabled("cpu"):  # bf16 products would amplify the tile transforms' rounding
            return False
        if min(self.net[0].in_channels, self.net[0].out_channels) < self.WINOGRAD_MIN_CHANNELS:
            return False
        return not torch.is_grad_enabled() or not (x.requires_grad or self.net[0].weight.requires_grad)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C_in, Hs, Ws) -> (N, C_out, Hs/f, Ws/f) (each stride-2 conv rounds up)."""
        if not self._use_winograd(x):
            if x.device.type == "cpu":
                # oneDNN's 3x3 convs and GroupNorm run ~25% faster on contiguous NCHW than on a
                # channels-last view on the CPU (1024 channels, AVX2; same numbers to 1e-5 relative)
                x = x.contiguous()
            return self.net(x)
        # the Winograd tiles are read channels-last: a channels-last view (the back-end's) needs no copy
        u = None  # one filter-transform buffer for the equal-shaped convs (151 MB at 1024 channels)
        for layer in self.net:
            if isinstance(layer, nn.Conv2d) and layer.stride == (1, 1):
                u = transform_weight(layer.weight, m=4, out=u)
                x = winograd_conv3x3(x, u, layer.bias, m=4)
            elif isinstance(layer, nn.ReLU):
                x = torch.relu_(x)  # the conv's fresh output
            else:
                x = layer(x)
        return x


class CoordinateEmbedding(nn.Module):
    """Fourier features of a point's position, projected to the aligner's width (not in the released
    model: an ablation input, ``coord_frequencies``).

    PTv3 sees positions only through its voxel grid: relative to the bounding box's corner, through
    neighbourhoods and serialisation order, so its output is (up to quantisation) blind to where the scene
    sits in the front-end's world frame. The point map's error lives in that frame; this embedding hands the
    position itself to the back-end: ``[x, sin(2^k π x), cos(2^k π x)]_{k < F}`` per axis → Linear.

    Args:
        frequencies: number of octaves F (≥ 1).
        dim: output width.
    """

    def __init__(self, frequencies: int, dim: int):
        super().__init__()
        self.register_buffer("bands", math.pi * 2.0 ** torch.arange(frequencies), persistent=False)
        self.proj = nn.Linear(3 + 6 * frequencies, dim)

    def forward(self, pts: torch.Tensor) -> torch.Tensor:
        """pts (..., 3) → (..., dim)."""
        x = (pts[..., None] * self.bands.to(pts.dtype)).flatten(-2)  # (..., 3F)
        return self.proj(torch.cat([pts, x.sin(), x.cos()], dim=-1))


def resize_grid(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear resize (align_corners False, no anti-alias) of (B, S, H, W, C) maps to (B, S, *size, C)."""
    B, S, H, W, C = x.shape
    y = F.interpolate(x.permute(0, 1, 4, 2, 3).flatten(0, 1), size=size, mode="bilinear", align_corners=False)
    return y.permute(0, 2, 3, 1).reshape(B, S, size[0], size[1], C)


class ZeroConvInjection:
    """Injection methods shared by the back-ends: ``zero_conv`` + ``gate_scale`` before the decoder and
    ``zero_conv_layers[i]`` + ``gate_scales[i]`` before block i (modules made by :meth:`_add_injection`)."""

    zero_conv: ZeroConvBlock
    gate_scale: nn.Parameter
    zero_conv_layers: nn.ModuleList
    gate_scales: nn.ParameterList

    def _add_injection(self, token_dim: int, depth: int, zero_conv: bool) -> None:
        self.zero_conv = ZeroConvBlock(token_dim, token_dim, token_dim, zero_init=zero_conv)
        self.gate_scale = nn.Parameter(torch.ones(1))
        self.zero_conv_layers = nn.ModuleList(
            [ZeroConvBlock(token_dim, token_dim, token_dim, zero_init=zero_conv) for _ in range(depth)]
        )
        self.gate_scales = nn.ParameterList([nn.Parameter(torch.ones(1)) for _ in range(depth)])

    @staticmethod
    def _tokens(x: torch.Tensor, batch: int) -> torch.Tensor:
        """(B·S, C, h, w) -> (B, S, h·w, C), row-major patch order."""
        BS, C, h, w = x.shape
        return x.permute(0, 2, 3, 1).reshape(batch, BS // batch, h * w, C)

    def pre_injection(self, voxel_feat_aligned: torch.Tensor, batch: int) -> torch.Tensor:
        """Added to the patch tokens before the decoder: (B, S, P', token_dim)."""
        return self._tokens(self.zero_conv(voxel_feat_aligned) * self.gate_scale, batch)

    def block_injection(self, index: int, voxel_feat_aligned: torch.Tensor, batch: int) -> torch.Tensor:
        """Injection ``index`` (2i before frame block i, 2i+1 before global block i): (B, S, P', C)."""
        return self._tokens(self.zero_conv_layers[index](voxel_feat_aligned) * self.gate_scales[index], batch)

    def injections(
        self, voxel_feat_aligned: torch.Tensor, batch: int
    ) -> tuple[torch.Tensor, Callable[[int], torch.Tensor]]:
        """The pre-decoder injection and a function of the block index for the per-block ones
        (computed lazily: 48 full-size maps at once would not fit)."""
        return (
            self.pre_injection(voxel_feat_aligned, batch),
            lambda index: self.block_injection(index, voxel_feat_aligned, batch),
        )


class BackEnd(ZeroConvInjection, nn.Module):
    """Sparse-voxel PTv3 back-end with zero-conv injection.

    Args:
        in_dim: width of the concatenated front-end features (encoder 1024 + decoder 2048).
        out_dim: aligner output = PTv3 input width.
        token_dim: front-end token width (DownBlock and zero-conv output).
        k_neighbors: voxels per point in the interpolation.
        depth: number of per-block injections (2 × 24 decoder blocks).
        voxel_size: voxel edge in the front-end's normalised space.
        interp_v2: give the voxels of the KNN their original-frame coordinates (bbox min added); the
            released checkpoint uses ``False``. Stored in the persistent buffer ``interp_v2``.
        zero_conv: zero-initialised injections (``False``: residual injections, the ablation).
        ptv3: PointTransformerV3 keyword arguments (defaults: the released configuration, with
            ``in_channels = out_dim``).
        patch_size: front-end patch size.
        point_grid_factor: points per patch side ``f``: the back-end's point grid is ``(f·H/p, f·W/p)``
            (released: 2, i.e. H/7 × W/7 for p = 14) and the DownBlock reduces it by ``f``. A denser grid
            gives the back-end more points a frame (an ablation setting; the parameters do not change).
        chunk_size: points per KNN chunk.
        downblock_conv_impl: :class:`DownBlock` ``conv_impl`` (same numbers to 1e-5; "direct" for oneDNN's).
        coord_frequencies: F > 0 adds a :class:`CoordinateEmbedding` of each point's position to its feature
            before voxelisation (an ablation input; adds ``coord_embed.*`` parameters); 0 (released): none.
        hash_base: accepted for parity with the reference signature; unused there too.
    """

    def __init__(
        self,
        in_dim: int = 3072,
        out_dim: int = 1024,
        token_dim: int = 1024,
        k_neighbors: int = 16,
        depth: int = 48,
        voxel_size: float = 0.01,
        interp_v2: bool = False,
        zero_conv: bool = True,
        ptv3: Mapping[str, Any] | None = None,
        patch_size: int = 14,
        chunk_size: int = 50_000,
        hash_base: int = 1024,
        downblock_conv_impl: str = "auto",
        point_grid_factor: int = 2,
        coord_frequencies: int = 0,
    ):
        super().__init__()
        if type(coord_frequencies) is not int or coord_frequencies < 0:
            raise InputError(f"BackEnd: coord_frequencies must be an integer >= 0, got {coord_frequencies!r}")
        self.register_buffer("interp_v2", torch.tensor(bool(interp_v2), dtype=torch.bool))
        self.k_neighbors, self.voxel_size, self.patch_size, self.chunk_size = (
            k_neighbors, voxel_size, patch_size, chunk_size
        )  # fmt: skip
        self.aligner = nn.Sequential(
            nn.Linear(in_dim, in_dim // 2), GELU(), nn.Linear(in_dim // 2, out_dim), GELU()
        )
        cfg = {"in_channels": out_dim, **dict(ptv3 or {})}
        self.point_transformer = PointTransformerV3(**cfg)
        ptv3_out = cfg.get("dec_channels", (1024,))[0] if not cfg.get("cls_mode") else cfg["enc_channels"][-1]
        self.downsample = DownBlock(ptv3_out, token_dim, token_dim, conv_impl=downblock_conv_impl,
                                    factor=point_grid_factor)  # fmt: skip
        self.point_grid_factor = point_grid_factor
        self.coord_embed = CoordinateEmbedding(coord_frequencies, out_dim) if coord_frequencies else None
        self._add_injection(token_dim, depth, zero_conv)

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys,
                              unexpected_keys, error_msgs):  # fmt: skip
        # Released checkpoints older than the interp_v2 option lack the buffer: they are v1.
        state_dict.setdefault(prefix + "interp_v2", torch.tensor(False, dtype=torch.bool))
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys,
                                      unexpected_keys, error_msgs)  # fmt: skip

    # -- points -> voxels -> PTv3 -> points ------------------------------------------------------------

    def voxel_data(
        self, pts: torch.Tensor, feats: torch.Tensor
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Voxelise per-sequence point sets.

        Args:
            pts: (B, N, 3) points; feats: (B, N, C).

        Returns:
            the PTv3 data dict (``feat`` (V, C), ``grid_coord`` (V, 3), ``coord`` (V, 3), ``batch`` (V,))
            and the bounding boxes (B, 2, 3).
        """
        B, N, C = feats.shape
        bbox = torch.stack([pts.amin(dim=1), pts.amax(dim=1)], dim=1)
        batch_ids = torch.arange(B, device=pts.device).repeat_interleave(N)
        vfeat, vidx = voxelize(pts.reshape(-1, 3), feats.reshape(-1, C), batch_ids, self.voxel_size, bbox)
        coord = self.voxel_size * vidx[:, 1:]
        if bool(self.interp_v2):
            coord = coord + bbox[vidx[:, 0], 0]
        data = {"feat": vfeat, "grid_coord": vidx[:, 1:], "coord": coord.to(pts.dtype), "batch": vidx[:, 0]}
        return data, bbox

    def forward(
        self, pts: torch.Tensor, feats: torch.Tensor, order_perms: Sequence[torch.Tensor] | None = None
    ) -> torch.Tensor:
        """Refine per-point features through the voxel transformer.

        Args:
            pts: (B, N, 3) points (normalised front-end space, detached).
            feats: (B, N, C) point features (aligner output).
            order_perms: PTv3 serialization-order permutations, one per pooling, optionally preceded by
                the pre-embedding one (reproducibility).

        Returns:
            (B, N, C_out) per-point features, KNN-interpolated from the voxels.
        """
        if pts.dim() != 3 or feats.dim() != 3 or pts.shape[:2] != feats.shape[:2]:
            raise InputError(
                f"BackEnd: pts {tuple(pts.shape)} and feats {tuple(feats.shape)} must be (B, N, ·)"
            )
        data, _ = self.voxel_data(pts, feats)
        out = self.point_transformer(data, order_perms=order_perms)
        return knn_interpolate(pts, data["coord"], out, data["batch"], self.k_neighbors, self.chunk_size)

    # -- front-end outputs -> patch-grid feature map -> injections --------------------------------------

    def point_features(
        self, enc: torch.Tensor, dec: torch.Tensor, world_points: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-point positions and features on the (f·H/p, f·W/p) grid, both detached.

        Args:
            enc: (B, S, P', C_enc) patch tokens that entered the decoder.
            dec: (B, S, P', C_dec) last aggregated layer, patch part.
            world_points: (B, S, H, W, 3) front-end point map.

        Returns:
            pts (B, S, Hs, Ws, 3) and feats (B, S, Hs, Ws, out_dim).
        """
        B, S, H, W, _ = world_points.shape
        h, w = H // self.patch_size, W // self.patch_size
        feat = torch.cat([enc, dec], dim=-1).detach().reshape(B, S, h, w, -1)
        feat = self.aligner(feat)
        size = (h * self.point_grid_factor, w * self.point_grid_factor)
        pts = resize_grid(world_points.detach(), size)
        feat = resize_grid(feat, size)
        if self.coord_embed is not None:
            feat = feat + self.coord_embed(pts)
        return pts, feat

    def voxel_feature_map(
        self,
        enc: torch.Tensor,
        dec: torch.Tensor,
        world_points: torch.Tensor,
        order_perms: Sequence[torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """``voxel_feat_aligned`` (B·S, token_dim, h, w): the back-end feature on the patch grid."""
        pts, feat = self.point_features(enc, dec, world_points)
        B, S, Hs, Ws, C = feat.shape
        out = self(pts.reshape(B, -1, 3), feat.reshape(B, -1, C), order_perms=order_perms)
        out = out.reshape(B * S, Hs, Ws, -1).permute(0, 3, 1, 2)  # a channels-last view
        return self.downsample(out.to(self.downsample.net[0].weight.dtype))
