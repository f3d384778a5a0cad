"""Point Transformer V3 against the reference fixture (tiny configuration, injected pooling orders)."""

from __future__ import annotations

import pytest
import torch

from amb3r.models.backend import PointTransformerV3

from shared_data import load_fixture


def _close(actual: torch.Tensor, expected: torch.Tensor, rel: float = 1e-4) -> None:
    assert actual.shape == expected.shape
    err = (actual - expected).abs().max().item()
    assert err <= rel * max(1.0, expected.abs().max().item()), err


@pytest.fixture(scope="module")
def fixture() -> dict:
    return load_fixture("ptv3_tiny")


def _model(cfg: dict, **overrides) -> PointTransformerV3:
    model = PointTransformerV3(**{**cfg["backbone_cfg"], **overrides}).eval()
    model.load_state_dict({k: v.float() for k, v in cfg["state_dict"].items()}, strict=True)
    return model


def test_state_dict_layout_matches_reference(fixture: dict) -> None:
    for cfg in fixture["configs"].values():
        mine = PointTransformerV3(**cfg["backbone_cfg"]).state_dict()
        assert list(mine) == list(cfg["state_dict"])
        assert all(mine[k].shape == v.shape for k, v in cfg["state_dict"].items())


def test_forward_matches_reference_with_stages(fixture: dict) -> None:
    for cfg in fixture["configs"].values():
        model = _model(cfg)
        with torch.no_grad():
            out, stages = model(fixture["inputs"], order_perms=cfg["pooling_order_perms"], return_stages=True)
        _close(out, cfg["outputs"]["feat"], rel=1e-5)
        for name, exp in cfg.get("intermediates", {}).items():
            got = stages[name.split(".")[1]]
            if name.startswith("enc."):
                assert torch.equal(got.grid_coord, exp["grid_coord"]), name
                assert torch.equal(got.batch, exp["batch"]), name
                assert torch.equal(got.order, exp["serialized_order"]), name
                _close(got.coord, exp["coord"], rel=1e-5)
                got = got.feat
            _close(got, exp["feat"], rel=1e-4)


def test_level0_serialization_matches_reference(fixture: dict) -> None:
    from amb3r.models.backend.serialization import serialize

    code, order, inverse, depth = serialize(fixture["inputs"]["grid_coord"], fixture["inputs"]["batch"])
    ser = fixture["serialization"]
    assert depth == ser["depth"]
    assert torch.equal(code, ser["code"]) and torch.equal(order, ser["order"])
    assert torch.equal(inverse, ser["inverse"])


def test_flash_grouping_equals_reference_when_batches_exceed_patch(fixture: dict) -> None:
    # Every level has ≥ 16 voxels per batch, so the flash grouping is the non-flash one (README).
    cfg = fixture["configs"]["depth1"]
    with torch.no_grad():
        out = _model(cfg, enable_flash=True)(fixture["inputs"], order_perms=cfg["pooling_order_perms"])
    _close(out, cfg["outputs"]["feat"], rel=1e-5)


def test_output_is_in_input_order_and_order_perms_matter(fixture: dict) -> None:
    cfg = fixture["configs"]["depth1"]
    model = _model(cfg)
    data = fixture["inputs"]
    perm = torch.randperm(data["feat"].shape[0], generator=torch.Generator().manual_seed(0))
    shuffled = {k: v[perm] for k, v in data.items()}
    with torch.no_grad():
        ref = model(data, order_perms=cfg["pooling_order_perms"])
        out = model(shuffled, order_perms=cfg["pooling_order_perms"])
    _close(out, ref[perm], rel=1e-5)


def test_order_perms_change_the_result_and_inference_is_deterministic(fixture: dict) -> None:
    # The fixture's 32-channel GroupNorm(32) makes pooled features nearly order-free, so use 64 channels.
    cfg = dict(fixture["configs"]["depth1"]["backbone_cfg"], in_channels=16, enc_channels=(64,) * 5,
               dec_channels=(64,) * 4)  # fmt: skip
    torch.manual_seed(0)
    model = PointTransformerV3(**cfg).eval()
    data = fixture["inputs"]
    perms = fixture["configs"]["depth1"]["pooling_order_perms"]
    identity = [torch.arange(4)] * 4
    with torch.no_grad():
        plain, plain2 = model(data), model(data)  # no perms at inference: orders kept as they are
        same = model(data, order_perms=identity)
        shuffled = model(data, order_perms=perms)
    assert torch.equal(plain, plain2)
    torch.testing.assert_close(same, plain, rtol=0, atol=0)
    assert (shuffled - plain).abs().max() > 1e-3
    seeded = PointTransformerV3(**cfg, shuffle_seed=3).eval()
    seeded.load_state_dict(model.state_dict())
    with torch.no_grad():
        assert torch.equal(seeded(data), seeded(data))


def test_short_windows_and_training_backward() -> None:
    # A batch with fewer voxels than the patch size is one short window (flash grouping), which for a
    # single batch equals the non-flash grouping (patch size shrunk to the batch size).
    g = torch.Generator().manual_seed(0)
    grid = torch.randperm(512, generator=g)[:10]
    grid = torch.stack([grid // 64, grid // 8 % 8, grid % 8], 1)
    data = dict(feat=torch.randn(10, 8, generator=g), grid_coord=grid, coord=grid.float() * 0.1,
                batch=torch.zeros(10, dtype=torch.long))  # fmt: skip
    cfg = dict(in_channels=8, enc_depths=(1, 1), enc_channels=(32, 32), enc_num_head=(2, 2),
               enc_patch_size=(16, 16), dec_depths=(1,), dec_channels=(32,), dec_num_head=(2,),
               dec_patch_size=(16,), stride=(2,), drop_path=0.0)  # fmt: skip
    torch.manual_seed(0)
    flash = PointTransformerV3(**cfg, enable_flash=True).eval()
    plain = PointTransformerV3(**cfg, enable_flash=False).eval()
    plain.load_state_dict(flash.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(flash(data), plain(data), rtol=1e-5, atol=1e-5)
    flash.train()
    flash(data).square().mean().backward()
    assert flash.embedding.stem.conv.weight.grad.abs().sum() > 0


def test_point_group_norm_accepts_a_single_point() -> None:
    from amb3r.models.backend.ptv3 import PointGroupNorm

    norm = PointGroupNorm(32, 32, eps=1e-3)
    torch.nn.init.normal_(norm.bias)
    assert torch.equal(norm(torch.randn(1, 32)), norm.bias.expand(1, 32))  # one channel per group
    wide = PointGroupNorm(32, 64, eps=1e-3)
    x = torch.randn(5, 64)
    torch.testing.assert_close(wide(x), torch.nn.functional.group_norm(x, 32, wide.weight, wide.bias, 1e-3))


def test_mlp_in_place_gelu_at_inference_is_bit_identical_and_training_still_backprops() -> None:
    from amb3r.models.backend.ptv3 import GELU, MLP

    x0 = torch.randn(50, 8)
    with torch.no_grad():  # in place at inference, the same values as nn.GELU
        want0 = torch.nn.functional.gelu(x0)
        h = x0.clone()
        assert GELU()(h).data_ptr() == h.data_ptr() and torch.equal(h, want0)
        with torch.autocast("cpu", dtype=torch.bfloat16):  # under autocast: out of place
            h = x0.clone()
            assert GELU()(h).data_ptr() != h.data_ptr() and torch.equal(h, x0)

    torch.manual_seed(0)
    mlp = MLP(16, 64).eval()
    x = torch.randn(300, 16)
    want = mlp.fc2(torch.nn.functional.gelu(mlp.fc1(x)))  # the out-of-place composition
    with torch.no_grad():
        got = mlp(x)
    with torch.inference_mode():
        got_inf = mlp(x)
    assert torch.equal(got, want.detach()) and torch.equal(got_inf, want.detach())
    y = mlp.train()(x.requires_grad_())  # with autograd the input of GELU is kept: no in-place op
    y.square().sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()


def test_mlp_row_chunks_at_inference_equal_the_whole(monkeypatch: pytest.MonkeyPatch) -> None:
    from amb3r.models.backend.ptv3 import MLP

    torch.manual_seed(1)
    mlp = MLP(16, 64).eval()
    x = torch.randn(300, 16)
    want = mlp(x)  # autograd on: one pass over all rows
    monkeypatch.setattr(MLP, "INFERENCE_CHUNK_ELEMENTS", 64 * 7)  # 7 rows a chunk, a 6-row tail
    with torch.no_grad():
        got = mlp(x)
    assert got.shape == want.shape
    # row for row the same products; a GEMM may block 7 rows differently from 300: 1e-6
    torch.testing.assert_close(got, want.detach(), rtol=1e-6, atol=1e-6)


def test_residual_adds_in_place_only_without_autograd() -> None:
    from amb3r.models.backend.ptv3 import residual

    shortcut, branch = torch.randn(5, 4), torch.randn(5, 4)
    want, s0 = shortcut + branch, shortcut.clone()
    with torch.no_grad():
        b = branch.clone()
        out = residual(shortcut, b)
        assert out.data_ptr() == b.data_ptr() and torch.equal(out, want) and torch.equal(shortcut, s0)
    b = branch.clone().requires_grad_()
    out = residual(shortcut, b)
    assert out.data_ptr() != b.data_ptr() and torch.equal(b.detach(), branch)
    out.sum().backward()
    assert torch.equal(b.grad, torch.ones(5, 4))
    with torch.no_grad():  # a broadcast branch is never written into
        assert residual(shortcut, torch.ones(4)).shape == (5, 4)


def test_attention_in_window_chunks_equals_the_plain_path(monkeypatch: pytest.MonkeyPatch) -> None:
    from amb3r.models.backend.ptv3 import SerializedAttention

    # every batch longer than the patch: all windows full (the tail re-uses entries), the chunked path
    g = torch.Generator().manual_seed(4)
    grid = torch.unique(torch.randint(0, 16, (700, 3), generator=g), dim=0)
    n = grid.shape[0]
    data = dict(feat=torch.randn(n, 8, generator=g), grid_coord=grid, coord=grid.float() * 0.1,
                batch=(torch.arange(n) >= n // 3).long())  # fmt: skip
    cfg = dict(in_channels=8, enc_depths=(1, 1), enc_channels=(64, 64), enc_num_head=(2, 2),
               enc_patch_size=(16, 16), dec_depths=(1,), dec_channels=(64,), dec_num_head=(2,),
               dec_patch_size=(16,), stride=(2,), drop_path=0.0)  # fmt: skip
    torch.manual_seed(0)
    model = PointTransformerV3(**cfg).eval()
    calls = []
    orig = SerializedAttention._forward_in_chunks
    monkeypatch.setattr(SerializedAttention, "_forward_in_chunks", lambda *a: calls.append(1) or orig(*a))
    want = model(data)  # autograd on: the plain path
    assert not calls
    monkeypatch.setattr(SerializedAttention, "INFERENCE_CHUNK_ELEMENTS", 3 * 64 * 16 * 3)  # 3 windows a chunk
    with torch.no_grad():
        got = model(data)
    assert calls, "the chunked path did not run"
    torch.testing.assert_close(got, want.detach(), rtol=1e-6, atol=1e-6)
