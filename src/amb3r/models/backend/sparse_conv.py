"""Submanifold sparse 3-D convolution in plain torch, from a kernel map built by hashing coordinates.

An output exists exactly at every active input site. For a kernel of size k (odd) and centre
c = k // 2::

    out[i] = bias + Σ_{(a, b, e) in [0, k)^3} W[:, a, b, e, :] · in[j]   where
             site_j = site_i + (a − c, b − c, e − c)  and j is active

with ``W`` stored ``(C_out, k, k, k, C_in)`` as spconv 2.x stores it, the kernel axes following the
grid-coordinate columns (x, y, z). When ``spconv`` is installed, ``impl="spconv"`` runs spconv's
kernel on the same weights instead (GPU builds; the CPU build is unreliable with several threads).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from amb3r.errors import InputError

_BITS = 18  # bits per (shifted) axis in the neighbour hash; grid indices are < 2**16


def _site_keys(indices: torch.Tensor, shift: int) -> torch.Tensor:
    b, x, y, z = indices.long().unbind(dim=1)
    return (b << (3 * _BITS)) | ((x + shift) << (2 * _BITS)) | ((y + shift) << _BITS) | (z + shift)


def build_kernel_map(indices: torch.Tensor, kernel_size: int) -> torch.Tensor:
    """Neighbour table of a submanifold convolution.

    Args:
        indices: (N, 4) int (batch, x, y, z) of the active sites, non-negative, unique.
        kernel_size: odd kernel size k.

    Returns:
        (k³, N) int64: entry [o, i] is the row of the active site at ``site_i + offset_o`` or −1, with
        offsets enumerated in (dx, dy, dz) row-major order, i.e. the flattened kernel axes of the weight.
    """
    if kernel_size % 2 != 1:
        raise InputError(f"sparse conv: kernel size must be odd, got {kernel_size}")
    if indices.numel() and int(indices[:, 1:].min()) < 0:
        raise InputError("sparse conv: grid coordinates must be non-negative")
    r = kernel_size // 2
    keys = _site_keys(indices, r)
    sorted_keys, perm = torch.sort(keys)
    ar = torch.arange(-r, r + 1, device=indices.device)
    d = torch.stack(torch.meshgrid(ar, ar, ar, indexing="ij"), dim=-1).reshape(-1, 3)
    # Shifting by r keeps every neighbour coordinate non-negative, so a neighbour's key is a sum.
    delta = (d[:, 0] << (2 * _BITS)) + (d[:, 1] << _BITS) + d[:, 2]
    query = keys.unsqueeze(0) + delta.unsqueeze(1)  # (k³, N)
    pos = torch.searchsorted(sorted_keys, query).clamp_max(max(keys.numel() - 1, 0))
    if keys.numel() == 0:
        return torch.full_like(query, -1)
    found = sorted_keys[pos] == query
    return torch.where(found, perm[pos], torch.full_like(pos, -1))


def kernel_pairs(kernel_map: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per offset, the (output row, input row) pairs of a kernel map: ``(rows, kernel_map[o, rows])``.

    Computed once per kernel map and cached beside it (every block of a level reuses it).
    """
    pairs = []
    for nbr in kernel_map:
        rows = torch.nonzero(nbr >= 0).squeeze(1)
        pairs.append((rows, nbr[rows]))
    return pairs


def submanifold_conv(
    feat: torch.Tensor,
    weight: torch.Tensor,
    kernel_map: torch.Tensor,
    bias: torch.Tensor | None = None,
    pairs: list[tuple[torch.Tensor, torch.Tensor]] | None = None,
) -> torch.Tensor:
    """Apply a submanifold conv given its kernel map.

    Args:
        feat: (N, C_in) features of the active sites.
        weight: (C_out, k, k, k, C_in).
        kernel_map: (k³, N) from :func:`build_kernel_map`.
        bias: (C_out,) or None.
        pairs: :func:`kernel_pairs` of ``kernel_map`` (computed here when None).

    Returns:
        (N, C_out).
    """
    C_out, C_in = weight.shape[0], weight.shape[-1]
    w = weight.reshape(C_out, -1, C_in)
    centre = w.shape[1] // 2
    if pairs is None:
        pairs = kernel_pairs(kernel_map)
    # Without autograd, gather the active pairs and multiply only those (gather-GEMM-scatter): on a
    # surface most offsets hit a fraction of the sites. With autograd, project every site and gather
    # afterwards: autograd then keeps `feat` once instead of one (pairs, C_in) copy per offset, which
    # would not fit in training at full size.
    gather_first = not (torch.is_grad_enabled() and (feat.requires_grad or weight.requires_grad))
    # The centre offset maps every site to itself: one dense matmul.
    out = feat @ w[:, centre].t()
    # On the CPU (no autocast: its products change dtype, out= buffers would not) one gather buffer and
    # one product buffer serve all offsets: a fresh (pairs, C) tensor per offset is a fresh mapping from
    # the allocator, whose page faults cost as much as the gather itself. CUDA's caching allocator has none.
    reuse = gather_first and feat.device.type == "cpu" and not torch.is_autocast_enabled("cpu")
    if reuse:
        n_max = max((rows.numel() for o, (rows, _) in enumerate(pairs) if o != centre), default=0)
        gathered = feat.new_empty(n_max, C_in)
        contrib = out.new_empty(n_max, C_out)
    for o, (rows, src) in enumerate(pairs):
        n = rows.numel()
        if o == centre or n == 0:
            continue
        wo = w[:, o].t()
        if reuse:
            part = torch.mm(torch.index_select(feat, 0, src, out=gathered[:n]), wo, out=contrib[:n])
        elif gather_first:
            part = feat.index_select(0, src) @ wo
        else:
            part = (feat @ wo)[src]
        out.index_add_(0, rows, part.to(out.dtype))  # mm's backward does not need `out`
    if bias is not None:
        out += bias.to(out.dtype)  # `out` is this function's own tensor
    return out


class SubMConv3d(nn.Module):
    """Submanifold 3-D convolution with spconv's parameter layout (``weight`` (C_out, k, k, k, C_in)).

    Args:
        in_channels, out_channels, kernel_size: as in spconv.
        bias: learnable bias.
        indice_key: name under which the kernel map is cached and shared (same coordinates).
        impl: ``"torch"`` (default) or ``"spconv"`` (needs spconv; same numbers, GPU speed).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        bias: bool = True,
        indice_key: str | None = None,
        impl: str = "torch",
    ):
        super().__init__()
        if impl not in ("torch", "spconv"):
            raise InputError(f"sparse conv impl must be 'torch' or 'spconv', got {impl!r}")
        self.in_channels, self.out_channels, self.kernel_size = in_channels, out_channels, kernel_size
        self.indice_key = indice_key or f"subm{kernel_size}"
        self.impl = impl
        self.weight = nn.Parameter(
            torch.empty(out_channels, kernel_size, kernel_size, kernel_size, in_channels)
        )
        self.bias = nn.Parameter(torch.empty(out_channels)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # spconv's default: kaiming-uniform over fan_in = k³·C_in.
        fan_in = self.in_channels * self.kernel_size**3
        bound = 1.0 / math.sqrt(fan_in)
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, feat: torch.Tensor, indices: torch.Tensor, cache: dict | None = None) -> torch.Tensor:
        """(N, C_in) features at the (N, 4) int sites (batch, x, y, z) -> (N, C_out).

        ``cache`` (a dict kept per point level) stores kernel maps by ``indice_key``.
        """
        if self.impl == "spconv":
            return self._forward_spconv(feat, indices)
        key = ("kernel_map", self.indice_key, self.kernel_size)
        entry = cache.get(key) if cache is not None else None
        if entry is None:
            kmap = build_kernel_map(indices, self.kernel_size)
            entry = (kmap, kernel_pairs(kmap))
            if cache is not None:
                cache[key] = entry
        return submanifold_conv(feat, self.weight, entry[0], self.bias, pairs=entry[1])

    def _forward_spconv(self, feat: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
        try:
            import spconv.pytorch as spconv
        except ImportError as err:  # pragma: no cover - GPU-only path
            raise InputError(
                "sparse conv impl 'spconv' needs the spconv package (pip install spconv-cu120); "
                "or set sparse_conv_impl: torch"
            ) from err
        shape = (indices[:, 1:].max(dim=0).values + 96).tolist()
        x = spconv.SparseConvTensor(feat, indices.int().contiguous(), shape, int(indices[:, 0].max()) + 1)
        conv = spconv.SubMConv3d(
            self.in_channels, self.out_channels, self.kernel_size, bias=False, indice_key=self.indice_key
        ).to(feat.device)
        conv.weight = self.weight  # share the parameter: same layout (C_out, k, k, k, C_in)
        out = conv(x).features
        return out + self.bias.to(out.dtype) if self.bias is not None else out
