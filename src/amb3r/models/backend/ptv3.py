"""Point Transformer V3 (docs/reference.md Model §4.4), in plain torch.

A U-Net over serialized voxels: a submanifold-conv embedding stem, five encoder stages (serialized
pooling between them), four decoder stages (serialized unpooling with skip connections). Every block
is xCPE (submanifold conv + Linear + LayerNorm) → serialized patch attention → MLP, pre-norm.
Parameter names and shapes equal the released checkpoint's ``backend.point_transformer.*`` keys.

Behaviours of the reference kept on purpose (they change the numbers):

* attention windows: per batch, the serialized voxels are cut into windows of ``patch_size``; a batch
  with more voxels is padded to a multiple of the patch size by re-using the entries preceding its last
  window; a batch with at most ``patch_size`` voxels is one shorter window. With ``enable_flash=False``
  the reference instead shrinks the patch size to the smallest per-batch voxel count;
* the "BN" layers are GroupNorm(32, eps 1e-3) on per-point (N, C) features;
* in the first block after an unpooling the conditional positional encoding convolves the skip branch
  only (the reference's sparse tensor is not refreshed after adding the coarse features);
* the four orders are permuted once before the embedding and at every pooling. The reference draws the
  permutations from the global RNG even at inference; here ``order_perms`` passes them in (the pooling
  ones, optionally preceded by the pre-embedding one), training draws them from the global RNG, and
  inference keeps them fixed unless ``shuffle_seed`` is set.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from amb3r.errors import InputError
from amb3r.models.backend.serialization import ORDERS, serialize, sort_codes
from amb3r.models.backend.sparse_conv import SubMConv3d


@dataclass
class PointLevel:
    """The voxels of one U-Net level and what is cached on them.

    Shapes: ``feat`` (N, C); ``coord`` (N, 3) float; ``grid_coord`` (N, 3) int64; ``batch`` (N,) int64;
    ``code`` / ``order`` / ``inverse`` (4, N) int64; ``conv_feat`` (N, C) the features the next
    submanifold conv reads.
    """

    feat: torch.Tensor
    coord: torch.Tensor
    grid_coord: torch.Tensor
    batch: torch.Tensor
    code: torch.Tensor
    order: torch.Tensor
    inverse: torch.Tensor
    depth: int
    conv_feat: torch.Tensor | None = None
    parent: PointLevel | None = None
    cluster: torch.Tensor | None = None
    cache: dict = field(default_factory=dict)

    @property
    def sites(self) -> torch.Tensor:
        """(N, 4) int64 (batch, x, y, z) sparse-conv sites."""
        if "sites" not in self.cache:
            self.cache["sites"] = torch.cat([self.batch.unsqueeze(1), self.grid_coord.long()], dim=1)
        return self.cache["sites"]

    @property
    def counts(self) -> list[int]:
        """Voxels per batch id 0..max(batch)."""
        if "counts" not in self.cache:
            self.cache["counts"] = torch.bincount(self.batch).tolist()
        return self.cache["counts"]


class PointGroupNorm(nn.GroupNorm):
    """GroupNorm of per-point features (N, C): each point's channels are normalised in groups.

    Same parameters and numbers as ``nn.GroupNorm``; it also accepts a single point when a group holds
    a single channel (torch refuses that case; its result is just the bias).
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[0] * x.shape[1] // self.num_groups > 1:
            return super().forward(x)
        g = x.reshape(x.shape[0], self.num_groups, -1)
        g = (g - g.mean(-1, keepdim=True)) / torch.sqrt(g.var(-1, unbiased=False, keepdim=True) + self.eps)
        return g.reshape_as(x) * self.weight + self.bias


def _group_norm(channels: int) -> nn.GroupNorm:
    if channels < 2 * 32:
        # legal (the reference's small test configs do it), but each group is a single channel of a
        # single point: the layer outputs its bias whatever the input
        warnings.warn(
            f"PTv3 GroupNorm(32) over {channels} channels per point normalises every feature to the bias: "
            "the output does not depend on the input; use >= 64 channels (the released model: >= 128)",
            stacklevel=3,
        )
    return PointGroupNorm(32, channels, eps=1e-3)


class DropPath(nn.Module):
    """Stochastic depth per point (dim 0), active only in training."""

    def __init__(self, p: float = 0.0):
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.p == 0.0 or not self.training:
            return x
        keep = 1.0 - self.p
        mask = x.new_empty(x.shape[0], *([1] * (x.dim() - 1))).bernoulli_(keep)
        return x * mask / keep


class GELU(nn.GELU):
    """Exact GELU that works in place when no gradient is recorded: at inference the back-end's
    activations are memory-bound on the CPU, and a second (N, C) buffer per call costs more than the
    arithmetic (the same values, bit for bit; with autograd the input is kept, as GELU's backward needs it).
    Callers pass a tensor nothing else reads (a Linear's / norm's fresh output)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled() or self.approximate != "none" or torch.is_autocast_enabled(x.device.type):
            return super().forward(x)  # autocast: leave its casting rules to the out-of-place op
        return torch.ops.aten.gelu_(x)


def cpu_inference(module: nn.Module, x: torch.Tensor) -> bool:
    """Whether ``module`` runs its chunked CPU inference path on ``x``: eval mode (no dropout), no
    autograd, no autocast, a CPU tensor. Otherwise the plain ops run (training, bf16, CUDA)."""
    if torch.is_grad_enabled() or module.training or x.device.type != "cpu":
        return False
    return not torch.is_autocast_enabled("cpu")


def residual(shortcut: torch.Tensor, branch: torch.Tensor) -> torch.Tensor:
    """``shortcut + branch``; without autograd added into ``branch`` (a fresh tensor of the caller's that
    nothing else reads): one (N, C) allocation less per residual, whose page faults are most of an add's
    cost at 1024 channels. Same values (addition commutes exactly)."""
    if torch.is_grad_enabled() or branch.dtype != shortcut.dtype or branch.shape != shortcut.shape:
        return shortcut + branch
    return branch.add_(shortcut)


class MLP(nn.Module):
    """fc1 → GELU → fc2 over (N, C) rows. On the CPU in eval mode without autograd the rows go in chunks of
    ``INFERENCE_CHUNK_ELEMENTS // hidden`` into one output buffer: the (N, 4C) hidden activation (248 MB
    at the released model's finest level) becomes one reused 16 MB block, with the same values per row."""

    INFERENCE_CHUNK_ELEMENTS = 1 << 22

    def __init__(self, channels: int, hidden: int, drop: float = 0.0):
        super().__init__()
        self.fc1 = nn.Linear(channels, hidden)
        self.act = GELU()
        self.fc2 = nn.Linear(hidden, channels)
        self.drop = nn.Dropout(drop)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        rows = max(1, self.INFERENCE_CHUNK_ELEMENTS // self.fc1.out_features)
        chunked = cpu_inference(self, x) and x.dim() == 2 and x.dtype == self.fc2.weight.dtype
        if not chunked or x.shape[0] <= 2 * rows:
            return self.drop(self.fc2(self.drop(self.act(self.fc1(x)))))
        out = x.new_empty(x.shape[0], self.fc2.out_features)
        for i in range(0, x.shape[0], rows):
            h = self.act(self.fc1(x[i : i + rows]))  # eval mode: the dropouts are the identity
            torch.addmm(self.fc2.bias, h, self.fc2.weight.t(), out=out[i : i + rows])
        return out


def _windows(counts: list[int], patch_size: int, device: torch.device) -> dict:
    """Padding of the serialized sequence into attention windows (the reference's flash grouping).

    Returns a dict with ``pad`` (P,) serialized position of each padded slot, ``unpad`` (N,) padded
    slot of each serialized position, ``full`` (W, K) padded slots of the full windows and ``short``
    a list of padded-slot ranges of the windows shorter than K.
    """
    K = patch_size
    pad, unpad, full, short = [], [], [], []
    start, start_pad = 0, 0
    for n in counts:
        if n == 0:
            continue
        n_pad = -(-n // K) * K if n > K else n
        idx = torch.arange(n, device=device)
        if n_pad != n:
            r = n % K
            # the tail of the last window re-uses the entries just before it
            idx = torch.cat([idx, idx[n_pad - 2 * K + r : n_pad - K]])
        pad.append(idx + start)
        unpad.append(torch.arange(n, device=device) + start_pad)
        if n_pad >= K:
            full.append(torch.arange(start_pad, start_pad + n_pad, device=device).view(-1, K))
        else:
            short.append((start_pad, start_pad + n_pad))
        start += n
        start_pad += n_pad
    empty = torch.zeros(0, K, dtype=torch.long, device=device)
    return {
        "pad": torch.cat(pad),
        "unpad": torch.cat(unpad),
        "full": torch.cat(full) if full else empty,
        "short": short,
        "cu_seqlens": torch.tensor(
            [0] + [int(s) for s in torch.cumsum(torch.tensor(_window_lengths(counts, K)), 0)],
            dtype=torch.int32,
            device=device,
        ),
    }


def _window_lengths(counts: list[int], K: int) -> list[int]:
    lengths = []
    for n in counts:
        if n == 0:
            continue
        lengths += [K] * (-(-n // K)) if n > K else [n]
    return lengths


class SerializedAttention(nn.Module):
    """Multi-head attention within windows of ``patch_size`` consecutive serialized voxels.

    Args:
        channels: C; num_heads: H (head dim C/H); patch_size: K; order_index: which of the level's
        four serializations this block uses; enable_flash: the reference's flash grouping (variable
        windows) rather than its non-flash one (K shrunk to the smallest batch); attn_impl: ``"sdpa"``
        (torch's scaled_dot_product_attention, any device) or ``"flash"`` (flash-attn's varlen kernel
        in fp16 as the reference, CUDA only); ``"auto"`` picks flash when available on CUDA.
    """

    INFERENCE_CHUNK_ELEMENTS = 1 << 22  # qkv elements per chunk of windows at inference (16 MB)

    def __init__(
        self,
        channels: int,
        num_heads: int,
        patch_size: int,
        qkv_bias: bool = True,
        qk_scale: float | None = None,
        attn_drop: float = 0.0,
        proj_drop: float = 0.0,
        order_index: int = 0,
        enable_flash: bool = True,
        upcast_attention: bool = False,
        upcast_softmax: bool = False,
        attn_impl: str = "sdpa",
    ):
        super().__init__()
        if channels % num_heads:
            raise InputError(f"PTv3: {channels} channels do not split into {num_heads} heads")
        if attn_impl not in ("sdpa", "flash", "auto"):
            raise InputError(f"PTv3 attn_impl must be 'sdpa', 'flash' or 'auto', got {attn_impl!r}")
        self.channels, self.num_heads, self.patch_size = channels, num_heads, patch_size
        self.scale = qk_scale or (channels // num_heads) ** -0.5
        self.order_index = order_index
        self.enable_flash = enable_flash
        self.upcast = upcast_attention or upcast_softmax
        self.attn_drop = attn_drop
        self.attn_impl = attn_impl
        self.qkv = nn.Linear(channels, channels * 3, bias=qkv_bias)
        self.proj = nn.Linear(channels, channels)
        self.proj_drop = nn.Dropout(proj_drop)

    def _window_layout(self, point: PointLevel) -> tuple[int, dict]:
        K = self.patch_size if self.enable_flash else min(min(c for c in point.counts if c), self.patch_size)
        key = ("windows", K)
        if key not in point.cache:
            point.cache[key] = _windows(point.counts, K, point.feat.device)
        return K, point.cache[key]

    def _use_flash(self, x: torch.Tensor) -> bool:
        if self.attn_impl == "sdpa" or not x.is_cuda:
            if self.attn_impl == "flash" and not x.is_cuda:
                raise InputError("PTv3 attn_impl 'flash' needs CUDA tensors; use attn_impl: sdpa on CPU")
            return False
        try:
            import flash_attn  # noqa: F401
        except ImportError as err:
            if self.attn_impl == "flash":
                raise InputError("PTv3 attn_impl 'flash' needs the flash-attn package") from err
            return False
        return True

    def forward(self, point: PointLevel) -> torch.Tensor:
        """(N, C) features of ``point`` (already normalised) -> (N, C) attention output, input order."""
        H, C = self.num_heads, self.channels
        K, win = self._window_layout(point)
        order = point.order[self.order_index][win["pad"]]  # padded slot -> voxel row
        inverse = win["unpad"][point.inverse[self.order_index]]  # voxel row -> its padded slot
        if not win["short"] and self._in_chunks(point.feat):
            return self._forward_in_chunks(point.feat, order, inverse, K)
        # gather the (N, C) input rather than the (P, 3C) projection: a third of the copy
        # row gathers as index_select: a plain row copy, unlike advanced indexing (3-13x at 64-256 channels)
        qkv = self.qkv(point.feat.index_select(0, order))  # (P, 3C)
        drop = self.attn_drop if self.training else 0.0
        if self._use_flash(qkv):  # pragma: no cover - needs CUDA + flash-attn
            import flash_attn

            out = (
                flash_attn.flash_attn_varlen_qkvpacked_func(
                    qkv.half().reshape(-1, 3, H, C // H),
                    win["cu_seqlens"],
                    max_seqlen=K,
                    dropout_p=drop,
                    softmax_scale=self.scale,
                )
                .reshape(-1, C)
                .to(qkv.dtype)
            )
        else:
            dtype = qkv.dtype
            if self.upcast:
                qkv = qkv.float()
            if not win["short"]:  # every window full: the padded sequence is the windows, no index copies
                out = self._attend(qkv, K, drop).to(dtype)
                return self.proj_drop(self.proj(out.index_select(0, inverse)))
            out = qkv.new_empty(qkv.shape[0], C, dtype=dtype)
            if win["full"].numel():
                out[win["full"].flatten()] = self._attend(qkv[win["full"].flatten()], K, drop).to(out.dtype)
            for a, b in win["short"]:
                out[a:b] = self._attend(qkv[a:b], b - a, drop).to(out.dtype)
        return self.proj_drop(self.proj(out.index_select(0, inverse)))

    def _in_chunks(self, feat: torch.Tensor) -> bool:
        return cpu_inference(self, feat) and feat.dtype == self.qkv.weight.dtype and self.attn_impl != "flash"

    def _forward_in_chunks(
        self, feat: torch.Tensor, order: torch.Tensor, inverse: torch.Tensor, K: int
    ) -> torch.Tensor:
        """The full-window path at inference on the CPU, a run of whole windows at a time: gather, qkv,
        attention and the output projection per ``INFERENCE_CHUNK_ELEMENTS`` of qkv, each voxel's row
        copied from the chunk that holds its slot. The (P, 3C) projection and its copies (~0.5 GB of fresh
        pages per block at the released model's finest level) become reused blocks; windows are
        independent and the projections row-wise, so the values are the same."""
        P, C = order.numel(), self.channels
        step = max(1, self.INFERENCE_CHUNK_ELEMENTS // (K * 3 * C)) * K
        by_slot = torch.argsort(inverse)  # voxel rows in slot order: a chunk's voxels are a contiguous run
        starts = torch.arange(0, P + step, step, device=inverse.device).clamp_max(P)
        bounds = torch.searchsorted(inverse[by_slot], starts).tolist()
        out = feat.new_empty(feat.shape[0], C)
        for c, a in enumerate(range(0, P, step)):
            rows = by_slot[bounds[c] : bounds[c + 1]]
            if rows.numel() == 0:
                continue
            qkv = self.qkv(feat.index_select(0, order[a : a + step]))
            y = self.proj(self._attend(qkv.float() if self.upcast else qkv, K, 0.0).to(feat.dtype))
            out.index_copy_(0, rows, y.index_select(0, inverse[rows] - a))
        return out

    def _attend(self, qkv: torch.Tensor, K: int, drop: float) -> torch.Tensor:
        """(W·K, 3C) packed windows -> (W·K, C)."""
        H, C = self.num_heads, self.channels
        q, k, v = qkv.reshape(-1, K, 3, H, C // H).permute(2, 0, 3, 1, 4).unbind(0)  # (W, H, K, d)
        o = F.scaled_dot_product_attention(q, k, v, dropout_p=drop, scale=self.scale)
        return o.transpose(1, 2).reshape(-1, C)


class Block(nn.Module):
    """xCPE → attention → MLP, pre-norm (or post-norm), with stochastic depth.

    Parameter names: ``cpe.{0: SubMConv3d, 1: Linear, 2: LayerNorm}``, ``norm1.0``, ``attn``,
    ``norm2.0``, ``mlp.0.{fc1, fc2}``.
    """

    def __init__(
        self,
        channels: int,
        num_heads: int,
        patch_size: int,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        qk_scale: float | None = None,
        attn_drop: float = 0.0,
        proj_drop: float = 0.0,
        drop_path: float = 0.0,
        pre_norm: bool = True,
        order_index: int = 0,
        cpe_indice_key: str | None = None,
        enable_flash: bool = True,
        upcast_attention: bool = False,
        upcast_softmax: bool = False,
        attn_impl: str = "sdpa",
        sparse_conv_impl: str = "torch",
    ):
        super().__init__()
        self.pre_norm = pre_norm
        self.cpe = nn.ModuleList(
            [
                SubMConv3d(
                    channels, channels, 3, bias=True, indice_key=cpe_indice_key, impl=sparse_conv_impl
                ),
                nn.Linear(channels, channels),
                nn.LayerNorm(channels),
            ]
        )
        self.norm1 = nn.ModuleList([nn.LayerNorm(channels)])
        self.attn = SerializedAttention(
            channels, num_heads, patch_size, qkv_bias, qk_scale, attn_drop, proj_drop, order_index,
            enable_flash, upcast_attention, upcast_softmax, attn_impl,
        )  # fmt: skip
        self.norm2 = nn.ModuleList([nn.LayerNorm(channels)])
        self.mlp = nn.ModuleList([MLP(channels, int(channels * mlp_ratio), proj_drop)])
        self.drop_path = DropPath(drop_path)

    def forward(self, point: PointLevel) -> PointLevel:
        conv, lin, ln = self.cpe
        conv_in = point.conv_feat if point.conv_feat is not None else point.feat
        feat = residual(point.feat, ln(lin(conv(conv_in, point.sites, point.cache))))
        x = self.norm1[0](feat) if self.pre_norm else feat
        point.feat = x
        feat = residual(feat, self.drop_path(self.attn(point)))
        if not self.pre_norm:
            feat = self.norm1[0](feat)
        x = self.norm2[0](feat) if self.pre_norm else feat
        feat = residual(feat, self.drop_path(self.mlp[0](x)))
        if not self.pre_norm:
            feat = self.norm2[0](feat)
        point.feat = feat
        point.conv_feat = feat
        return point


class SerializedPooling(nn.Module):
    """Stride-2 pooling over serialization-code parents: Linear, max over children, GroupNorm, GELU.

    Parameter names: ``proj``, ``norm.0``.
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int = 2):
        super().__init__()
        if stride < 2 or stride & (stride - 1):
            raise InputError(f"PTv3 pooling stride must be a power of two ≥ 2, got {stride}")
        self.pooling_depth = (stride - 1).bit_length()
        self.proj = nn.Linear(in_channels, out_channels)
        self.norm = nn.ModuleList([_group_norm(out_channels)])
        self.act = GELU()

    def forward(self, point: PointLevel, perm: torch.Tensor | None) -> PointLevel:
        pd = self.pooling_depth if self.pooling_depth <= point.depth else 0
        code = point.code >> (3 * pd)
        _, cluster, counts = torch.unique(code[0], sorted=True, return_inverse=True, return_counts=True)
        indices = torch.argsort(cluster, stable=True)
        head = indices[torch.cumsum(counts, 0) - counts]  # first child of every parent
        code = code[:, head]
        order, inverse = sort_codes(code)
        if perm is not None:
            code, order, inverse = code[perm], order[perm], inverse[perm]
        M = counts.shape[0]
        proj = self.proj(point.feat)
        index = cluster.unsqueeze(1).expand_as(proj)
        feat = proj.new_zeros(M, proj.shape[1]).scatter_reduce(0, index, proj, "amax", include_self=False)
        coord = point.coord.new_zeros(M, 3).index_add_(0, cluster, point.coord) / counts.unsqueeze(1)
        feat = self.act(self.norm[0](feat))
        return PointLevel(
            feat=feat,
            coord=coord,
            grid_coord=point.grid_coord[head] >> pd,
            batch=point.batch[head],
            code=code,
            order=order,
            inverse=inverse,
            depth=point.depth - pd,
            conv_feat=feat,
            parent=point,
            cluster=cluster,
        )


class SerializedUnpooling(nn.Module):
    """Back to the parent level: ``proj_skip(parent) + proj(coarse)[cluster]``.

    Parameter names: ``proj.{0: Linear, 1: GroupNorm}``, ``proj_skip.{0, 1}``.
    """

    def __init__(self, in_channels: int, skip_channels: int, out_channels: int):
        super().__init__()
        self.proj = nn.Sequential(nn.Linear(in_channels, out_channels), _group_norm(out_channels), GELU())
        self.proj_skip = nn.Sequential(
            nn.Linear(skip_channels, out_channels), _group_norm(out_channels), GELU()
        )

    def forward(self, point: PointLevel) -> PointLevel:
        parent, cluster = point.parent, point.cluster
        if parent is None or cluster is None:
            raise InputError("PTv3 unpooling reached a level without a pooling parent")
        skip = self.proj_skip(parent.feat)
        parent.feat = residual(skip, self.proj(point.feat).index_select(0, cluster))
        parent.conv_feat = skip  # the reference's sparse tensor still holds the skip branch only
        return parent


class Embedding(nn.Module):
    """Stem: SubMConv3d (k 5, no bias) → GroupNorm → GELU. Names ``stem.conv``, ``stem.norm``."""

    def __init__(self, in_channels: int, embed_channels: int, sparse_conv_impl: str = "torch"):
        super().__init__()
        self.stem = nn.Module()
        self.stem.conv = SubMConv3d(
            in_channels, embed_channels, 5, bias=False, indice_key="stem", impl=sparse_conv_impl
        )
        self.stem.norm = _group_norm(embed_channels)
        self.stem.act = GELU()

    def forward(self, point: PointLevel) -> PointLevel:
        s = self.stem
        point.feat = s.act(s.norm(s.conv(point.feat, point.sites, point.cache)))
        point.conv_feat = point.feat
        return point


def _linspace(end: float, n: int) -> list[float]:
    """``torch.linspace(0, end, n)`` as floats, on the CPU (works under a meta default device)."""
    return torch.linspace(0, end, n, device="cpu").tolist()


class _Stage(nn.Module):
    """One encoder stage (``down`` + ``block{i}``) or decoder stage (``up`` + ``block{i}``)."""


class PointTransformerV3(nn.Module):
    """Point Transformer V3 U-Net. Keyword arguments are the reference's ``backbone_cfg`` keys, with
    the released model's values as defaults, plus the implementation switches ``attn_impl``
    (``sdpa`` | ``flash`` | ``auto``), ``sparse_conv_impl`` (``torch`` | ``spconv``) and
    ``shuffle_seed`` (seeded order shuffling at inference). The ``pdnorm_*`` options are accepted for
    config compatibility; PDNorm itself (``pdnorm_bn`` / ``pdnorm_ln``) and RPE are not supported.
    """

    def __init__(
        self,
        in_channels: int = 1024,
        order: tuple[str, ...] | list[str] | str = ORDERS,
        stride: tuple[int, ...] = (2, 2, 2, 2),
        enc_depths: tuple[int, ...] = (2, 2, 2, 6, 2),
        enc_channels: tuple[int, ...] = (128, 128, 128, 256, 512),
        enc_num_head: tuple[int, ...] = (2, 4, 8, 16, 32),
        enc_patch_size: tuple[int, ...] = (64, 64, 64, 64, 64),
        dec_depths: tuple[int, ...] = (2, 2, 2, 2),
        dec_channels: tuple[int, ...] = (1024, 256, 128, 256),
        dec_num_head: tuple[int, ...] = (32, 8, 8, 16),
        dec_patch_size: tuple[int, ...] = (64, 64, 64, 64),
        mlp_ratio: float = 4,
        qkv_bias: bool = True,
        qk_scale: float | None = None,
        attn_drop: float = 0.0,
        proj_drop: float = 0.0,
        drop_path: float = 0.3,
        pre_norm: bool = True,
        shuffle_orders: bool = True,
        enable_rpe: bool = False,
        enable_flash: bool = True,
        upcast_attention: bool = False,
        upcast_softmax: bool = False,
        cls_mode: bool = False,
        pdnorm_bn: bool = False,
        pdnorm_ln: bool = False,
        pdnorm_decouple: bool = True,
        pdnorm_adaptive: bool = False,
        pdnorm_affine: bool = True,
        pdnorm_conditions: tuple[str, ...] = ("ScanNet", "S3DIS", "Structured3D"),
        attn_impl: str = "sdpa",
        sparse_conv_impl: str = "torch",
        shuffle_seed: int | None = None,
    ):
        super().__init__()
        if enable_rpe or pdnorm_bn or pdnorm_ln:
            raise InputError(
                "PTv3: enable_rpe and PDNorm are not supported (the released model uses neither)"
            )
        self.order = (order,) if isinstance(order, str) else tuple(order)
        n = len(enc_depths)
        lengths = [len(enc_channels), len(enc_num_head), len(enc_patch_size), len(stride) + 1]
        if not cls_mode:
            lengths += [
                len(dec_depths) + 1,
                len(dec_channels) + 1,
                len(dec_num_head) + 1,
                len(dec_patch_size) + 1,
            ]
        if any(m != n for m in lengths):
            raise InputError(f"PTv3: inconsistent stage lists for {n} encoder stages")
        self.num_stages, self.cls_mode = n, cls_mode
        self.shuffle_orders, self.shuffle_seed = shuffle_orders, shuffle_seed
        common = dict(
            mlp_ratio=mlp_ratio, qkv_bias=qkv_bias, qk_scale=qk_scale, attn_drop=attn_drop,
            proj_drop=proj_drop, pre_norm=pre_norm, enable_flash=enable_flash,
            upcast_attention=upcast_attention, upcast_softmax=upcast_softmax, attn_impl=attn_impl,
            sparse_conv_impl=sparse_conv_impl,
        )  # fmt: skip

        self.embedding = Embedding(in_channels, enc_channels[0], sparse_conv_impl)
        enc_dp = _linspace(drop_path, sum(enc_depths))
        self.enc = nn.Module()
        for s in range(n):
            stage = _Stage()
            if s > 0:
                stage.down = SerializedPooling(enc_channels[s - 1], enc_channels[s], stride[s - 1])
            for i in range(enc_depths[s]):
                stage.add_module(
                    f"block{i}",
                    Block(
                        enc_channels[s], enc_num_head[s], enc_patch_size[s],
                        drop_path=enc_dp[sum(enc_depths[:s]) + i], order_index=i % len(self.order),
                        cpe_indice_key=f"stage{s}", **common,
                    ),
                )  # fmt: skip
            self.enc.add_module(f"enc{s}", stage)
        if not cls_mode:
            dec_dp = _linspace(drop_path, sum(dec_depths))
            chans = list(dec_channels) + [enc_channels[-1]]
            self.dec = nn.Module()
            for s in reversed(range(n - 1)):
                dp = dec_dp[sum(dec_depths[:s]) : sum(dec_depths[: s + 1])][::-1]
                stage = _Stage()
                stage.up = SerializedUnpooling(chans[s + 1], enc_channels[s], chans[s])
                for i in range(dec_depths[s]):
                    stage.add_module(
                        f"block{i}",
                        Block(
                            chans[s], dec_num_head[s], dec_patch_size[s], drop_path=dp[i],
                            order_index=i % len(self.order), cpe_indice_key=f"stage{s}", **common,
                        ),
                    )  # fmt: skip
                self.dec.add_module(f"dec{s}", stage)

    def _perm(self, explicit: torch.Tensor | None, generator: torch.Generator | None) -> torch.Tensor | None:
        if explicit is not None:
            return explicit.long()
        if self.training:
            return torch.randperm(len(self.order))
        if generator is not None:
            return torch.randperm(len(self.order), generator=generator)
        return None

    def forward(
        self,
        data: dict,
        order_perms: list[torch.Tensor] | None = None,
        return_stages: bool = False,
    ) -> torch.Tensor | tuple[torch.Tensor, dict]:
        """Run the U-Net.

        Args:
            data: ``feat`` (N, C_in), ``grid_coord`` (N, 3) int, ``coord`` (N, 3), ``batch`` (N,) int64.
            order_perms: permutations of ``range(len(order))``, as the reference's ``randperm`` draws:
                one per pooling (``num_stages − 1``), applied to the orders after each pooling; or
                ``num_stages``, whose first is applied once before the embedding (the reference does that
                at inference too) and the rest at the poolings. Explicit permutations apply in train and
                eval mode alike, so a run can reproduce the reference's draws exactly.
            return_stages: also return a dict of the encoder-stage levels (``enc0`` ...) and decoder
                features (``dec3`` ...) for debugging.

        Returns:
            (N, C_out) features of the input voxels in input order (and the stage dict).
        """
        first = None
        if order_perms is not None:
            if len(order_perms) == self.num_stages:
                first, order_perms = order_perms[0], list(order_perms[1:])
            elif len(order_perms) != self.num_stages - 1:
                raise InputError(
                    f"PTv3: order_perms needs {self.num_stages - 1} permutations (one per pooling) or "
                    f"{self.num_stages} (the pre-embedding one first), got {len(order_perms)}"
                )
        generator = None
        if not self.training and self.shuffle_seed is not None:
            generator = torch.Generator().manual_seed(self.shuffle_seed)
        grid = data["grid_coord"].long()
        batch = data["batch"].long()
        code, order, inverse, depth = serialize(grid, batch, self.order)
        if first is not None or (self.shuffle_orders and (self.training or generator is not None)):
            perm = self._perm(first, generator)
            code, order, inverse = code[perm], order[perm], inverse[perm]
        point = PointLevel(data["feat"], data["coord"], grid, batch, code, order, inverse, depth)
        point = self.embedding(point)
        stages = {}
        for s in range(self.num_stages):
            stage = getattr(self.enc, f"enc{s}")
            if s > 0:
                perm = self._perm(order_perms[s - 1] if order_perms is not None else None, generator)
                point = stage.down(point, perm)
            for name, block in stage.named_children():
                if name.startswith("block"):
                    point = block(point)
            if return_stages:
                stages[f"enc{s}"] = PointLevel(**{**point.__dict__, "cache": {}})
        if not self.cls_mode:
            for s in reversed(range(self.num_stages - 1)):
                stage = getattr(self.dec, f"dec{s}")
                point = stage.up(point)
                for name, block in stage.named_children():
                    if name.startswith("block"):
                        point = block(point)
                if return_stages:
                    stages[f"dec{s}"] = point.feat
        return (point.feat, stages) if return_stages else point.feat
