"""Submanifold conv against dense conv3d (a fully active grid, and a masked one)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from amb3r.models.backend.sparse_conv import SubMConv3d, build_kernel_map


def _dense_reference(conv: SubMConv3d, grid: torch.Tensor, feat: torch.Tensor, shape: tuple[int, int, int]):
    """Dense conv of the zero-filled volume, read at the active sites (what a submanifold conv is)."""
    vol = torch.zeros(1, feat.shape[1], *shape)
    vol[0, :, grid[:, 0], grid[:, 1], grid[:, 2]] = feat.t()
    w = conv.weight.permute(0, 4, 1, 2, 3)  # (out, k, k, k, in) -> (out, in, k, k, k)
    out = F.conv3d(vol, w, conv.bias, padding=conv.kernel_size // 2)
    return out[0, :, grid[:, 0], grid[:, 1], grid[:, 2]].t()


@pytest.mark.parametrize("kernel_size, density", [(3, 1.0), (3, 0.3), (5, 0.4)])
def test_submanifold_conv_equals_dense_conv_at_active_sites(kernel_size: int, density: float) -> None:
    g = torch.Generator().manual_seed(kernel_size)
    shape = (6, 5, 7)
    ar = [torch.arange(s) for s in shape]
    grid = torch.stack(torch.meshgrid(*ar, indexing="ij"), -1).reshape(-1, 3)
    grid = grid[torch.rand(grid.shape[0], generator=g) < density]
    perm = torch.randperm(grid.shape[0], generator=g)  # site order must not matter
    grid = grid[perm]
    feat = torch.randn(grid.shape[0], 4, generator=g)
    conv = SubMConv3d(4, 3, kernel_size, bias=True)
    sites = torch.cat([torch.zeros(grid.shape[0], 1, dtype=torch.long), grid], 1)
    out = conv(feat, sites)
    torch.testing.assert_close(out, _dense_reference(conv, grid, feat, shape), rtol=1e-5, atol=1e-5)


def test_batches_do_not_see_each_other_and_kernel_map_is_cached() -> None:
    grid = torch.tensor([[1, 1, 1], [1, 1, 2]])
    sites = torch.cat([torch.tensor([[0], [1]]), grid], 1)  # same place, different batches... neighbours
    kmap = build_kernel_map(sites, 3)
    assert (kmap[13] == torch.tensor([0, 1])).all()  # centre offset maps to itself
    assert (kmap[torch.arange(27) != 13] == -1).all()  # the other site is in another batch
    conv = SubMConv3d(2, 2, 3)
    cache: dict = {}
    conv(torch.randn(2, 2), sites, cache)
    assert any(k[0] == "kernel_map" for k in cache)


@pytest.mark.parametrize("kernel_size", [3, 5])
def test_gather_first_inference_path_equals_the_autograd_path(kernel_size: int) -> None:
    # no autograd: gather the active pairs then multiply; autograd: multiply every site then gather
    g = torch.Generator().manual_seed(7)
    grid = torch.unique(torch.randint(0, 12, (400, 3), generator=g), dim=0)
    sites = torch.cat([torch.randint(0, 2, (grid.shape[0], 1), generator=g), grid], 1)
    conv = SubMConv3d(16, 8, kernel_size)
    feat = torch.randn(grid.shape[0], 16, generator=g)
    with torch.no_grad():
        fast = conv(feat, sites, {})
    slow = conv(feat.requires_grad_(True), sites, {})
    assert slow.requires_grad
    torch.testing.assert_close(fast, slow.detach(), rtol=1e-6, atol=1e-6)


def test_inference_under_cpu_autocast_runs_in_bf16() -> None:
    # autocast changes the products' dtype: the CPU inference path's reused fp32 buffers must step aside
    g = torch.Generator().manual_seed(3)
    grid = torch.unique(torch.randint(0, 10, (300, 3), generator=g), dim=0)
    sites = torch.cat([torch.zeros(grid.shape[0], 1, dtype=torch.long), grid], 1)
    conv = SubMConv3d(16, 8, 3)
    feat = torch.randn(grid.shape[0], 16, generator=g)
    with torch.no_grad():
        want = conv(feat, sites, {})
        with torch.autocast("cpu", dtype=torch.bfloat16):
            got = conv(feat, sites, {})
    assert got.dtype == torch.bfloat16
    torch.testing.assert_close(got.float(), want, rtol=0.05, atol=0.05)
