"""Winograd F(m×m, 3×3) convolution against the direct conv, and the DownBlock's choice of path."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from amb3r.errors import InputError
from amb3r.models.backend.backend import DownBlock
from amb3r.models.backend.winograd import transform_weight, winograd_conv3x3


def _rel(a: torch.Tensor, ref: torch.Tensor) -> float:
    return ((a.double() - ref).abs().max() / ref.abs().max()).item()


@pytest.mark.parametrize("m", [2, 4])
@pytest.mark.parametrize("hw", [(13, 17), (8, 8), (1, 5)])
def test_winograd_matches_float64_conv(m: int, hw: tuple[int, int]) -> None:
    g = torch.Generator().manual_seed(m)
    x = torch.randn(3, 96, *hw, generator=g)
    w = torch.randn(80, 96, 3, 3, generator=g) / 30
    b = torch.randn(80, generator=g)
    ref = F.conv2d(x.double(), w.double(), b.double(), padding=1)
    for chunk in (1, 2, 3):
        y = winograd_conv3x3(x, transform_weight(w, m), b, m=m, chunk=chunk)
        assert y.shape == ref.shape and y.is_contiguous()
        # measured: F(2x2) ~2e-7, F(4x4) ~3e-6 of the largest output (the direct fp32 conv: ~1e-6)
        assert _rel(y, ref) < (2e-6 if m == 2 else 3e-5)
    no_bias = winograd_conv3x3(x, transform_weight(w, m), None, m=m)
    assert _rel(no_bias, F.conv2d(x.double(), w.double(), None, padding=1)) < 3e-5


def test_filter_transform_into_a_reused_buffer() -> None:
    g = torch.Generator().manual_seed(2)
    w1, w2 = torch.randn(12, 8, 3, 3, generator=g), torch.randn(12, 8, 3, 3, generator=g)
    u1 = transform_weight(w1)
    fresh = transform_weight(w2).clone()
    u2 = transform_weight(w2, out=u1)  # the DownBlock's convs share one buffer
    assert u2.data_ptr() == u1.data_ptr() and torch.equal(u2, fresh)
    other = transform_weight(torch.randn(12, 6, 3, 3, generator=g), out=u1)  # another shape: a new one
    assert other.shape == (36, 6, 12) and other.data_ptr() != u1.data_ptr()


def test_winograd_rejects_a_filter_of_another_tile_size() -> None:
    w = torch.randn(8, 4, 3, 3)
    with pytest.raises(ValueError, match="F\\(4x4"):
        winograd_conv3x3(torch.randn(1, 4, 6, 6), transform_weight(w, 2), m=4)


def test_downblock_paths() -> None:
    torch.manual_seed(0)
    block = DownBlock(256, 256, 256).eval()
    direct = DownBlock(256, 256, 256, conv_impl="direct").eval()
    direct.load_state_dict(block.state_dict())
    x = torch.randn(2, 256, 11, 14)
    with torch.no_grad():
        # the float64 DownBlock: the same modules in double precision
        block64 = DownBlock(256, 256, 256, conv_impl="direct").double().eval()
        block64.load_state_dict({k: v.double() for k, v in block.state_dict().items()})
        want = block64(x.double())
        fast, slow = block(x), direct(x)
    assert block._use_winograd(x) is False  # grad mode on, weights need grad: the training path
    with torch.no_grad():
        assert block._use_winograd(x) and not direct._use_winograd(x)
    assert fast.shape == (2, 256, 6, 7)
    assert _rel(fast, want) < 2e-5 and _rel(slow, want) < 2e-5
    # with a gradient the direct conv runs: the same result bit for bit as the plain modules
    x.requires_grad_(True)
    out = block(x)
    torch.testing.assert_close(out, block.net(x), rtol=0, atol=0)
    out.sum().backward()
    assert x.grad is not None
    # under CPU autocast (bf16 products) the direct conv runs
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        assert not block._use_winograd(x.detach())
    # narrow (tiny) blocks keep the direct conv
    with torch.no_grad():
        assert not DownBlock(32, 32, 32)._use_winograd(torch.randn(1, 32, 8, 8))


def test_downblock_rejects_unknown_impl() -> None:
    with pytest.raises(InputError, match="conv_impl"):
        DownBlock(32, 32, 32, conv_impl="fft")
