"""BackEnd against the reference `BackEnd.forward` fixture, the released layout, and injection behaviour."""

from __future__ import annotations

import json

import pytest
import torch

from amb3r.models.backend import BackEnd
from amb3r.models.scale_head import ScaleProjector

from shared_data import load_fixture, shared_path


def _close(actual: torch.Tensor, expected: torch.Tensor, rel: float = 1e-5) -> None:
    assert actual.shape == expected.shape
    err = (actual - expected).abs().max().item()
    assert err <= rel * max(1.0, expected.abs().max().item()), err


@pytest.fixture(scope="module")
def case() -> dict:
    return load_fixture("voxel_mean")["backend_forward"]


@pytest.fixture(scope="module")
def ptv3_cfg() -> dict:
    return load_fixture("ptv3_tiny")["configs"]["depth1"]


def _tiny_backend(ptv3_cfg: dict, **kw) -> BackEnd:
    be = BackEnd(in_dim=32, out_dim=16, token_dim=32, depth=4, ptv3=ptv3_cfg["backbone_cfg"], **kw).eval()
    be.point_transformer.load_state_dict({k: v.float() for k, v in ptv3_cfg["state_dict"].items()})
    return be


@pytest.mark.parametrize("interp_v2", [False, True])
def test_backend_forward_matches_reference(case: dict, ptv3_cfg: dict, interp_v2: bool) -> None:
    i, o = case["inputs"], case["outputs"]
    be = _tiny_backend(
        ptv3_cfg, voxel_size=i["voxel_sizes"][0], k_neighbors=i["k_neighbors"], interp_v2=interp_v2
    )
    data, _ = be.voxel_data(i["pts"], i["feats"])
    for key in ("grid_coord", "batch"):
        assert torch.equal(data[key], o["data_dict"][key])
    _close(data["feat"], o["data_dict"]["feat"])
    _close(data["coord"], o["data_dict_coord_interp_v2_True"] if interp_v2 else o["data_dict"]["coord"])
    perms = o["pooling_order_perms"]
    with torch.no_grad():
        feat = be.point_transformer(data, order_perms=perms)
        _close(feat, o["ptv3_out_feat"], rel=1e-4)
        out = be(i["pts"], i["feats"], order_perms=perms)
    _close(out, o[f"level_feats_interp_v2_{interp_v2}"][0], rel=1e-4)


def test_full_size_layout_matches_released_checkpoint() -> None:
    manifest = json.loads(shared_path("reference", "checkpoints", "amb3r.json").read_text())["state_dict"]
    with torch.device("meta"):
        modules = {"backend.": BackEnd(), "front_end.metric_scale_projector.": ScaleProjector()}
    for prefix, module in modules.items():
        expected = [
            (e["key"][len(prefix) :], e["shape"], e["dtype"]) for e in manifest if e["key"].startswith(prefix)
        ]
        mine = [
            (k, list(v.shape), str(v.dtype).removeprefix("torch.")) for k, v in module.state_dict().items()
        ]
        assert mine == expected, prefix


def test_checkpoint_without_interp_v2_loads_as_v1(ptv3_cfg: dict) -> None:
    be = _tiny_backend(ptv3_cfg, interp_v2=True)
    sd = be.state_dict()
    assert sd["interp_v2"].item() is True
    del sd["interp_v2"]
    be.load_state_dict(sd, strict=True)
    assert be.interp_v2.item() is False


def test_injections_start_at_zero_and_shapes(ptv3_cfg: dict) -> None:
    torch.manual_seed(0)
    be = _tiny_backend(ptv3_cfg, voxel_size=0.2)
    B, S, H, W = 1, 2, 28, 42  # patch grid 2 x 3, point grid 4 x 6
    enc, dec = torch.randn(B, S, 6, 8), torch.randn(B, S, 6, 24, requires_grad=True)
    pts = torch.randn(B, S, H, W, 3, requires_grad=True)
    p, f = be.point_features(enc, dec, pts)
    assert p.shape == (B, S, 4, 6, 3) and f.shape == (B, S, 4, 6, 16)
    assert not p.requires_grad  # the back-end never back-propagates into the front-end outputs
    vfa = be.voxel_feature_map(enc, dec, pts)
    assert vfa.shape == (B * S, 32, 2, 3)
    pre, block = be.injections(vfa, B)
    assert pre.shape == (B, S, 6, 32) and torch.equal(pre, torch.zeros_like(pre))
    assert all(torch.equal(block(k), torch.zeros(B, S, 6, 32)) for k in range(4))
    residual = BackEnd(
        in_dim=32, out_dim=16, token_dim=32, depth=2, zero_conv=False, ptv3=ptv3_cfg["backbone_cfg"]
    )
    assert residual.pre_injection(vfa, B).abs().sum() > 0


@pytest.mark.parametrize("factor", [4, 8])
def test_denser_point_grid_same_parameters(ptv3_cfg: dict, factor: int) -> None:
    """point_grid_factor: f points per patch side, reduced by f in the DownBlock; the state dict is the
    released layout whatever f is (so one checkpoint loads at every factor)."""
    torch.manual_seed(0)
    dense = _tiny_backend(ptv3_cfg, voxel_size=0.2, point_grid_factor=factor)
    plain = _tiny_backend(ptv3_cfg, voxel_size=0.2)
    shapes = {k: v.shape for k, v in plain.state_dict().items()}
    assert {k: v.shape for k, v in dense.state_dict().items()} == shapes
    dense.load_state_dict(plain.state_dict())
    B, S, H, W = 1, 2, 28, 42  # patch grid 2 x 3
    enc, dec, pts = torch.randn(B, S, 6, 8), torch.randn(B, S, 6, 24), torch.randn(B, S, H, W, 3)
    p, f = dense.point_features(enc, dec, pts)
    assert p.shape == (B, S, 2 * factor, 3 * factor, 3) and f.shape[:4] == p.shape[:4]
    with torch.no_grad():
        vfa = dense.voxel_feature_map(enc, dec, pts)
        assert vfa.shape == (B * S, 32, 2, 3)
        assert not torch.allclose(vfa, plain.voxel_feature_map(enc, dec, pts))  # it does see more points
    with pytest.raises(Exception, match="factor"):
        _tiny_backend(ptv3_cfg, point_grid_factor=3)


def test_coordinate_embedding_makes_the_backend_see_where_points_are() -> None:
    """The released back-end sees positions only relative to the bounding box: shifting the whole point
    map (by a multiple of the voxel size, on a dyadic lattice so that every step is exact) leaves its
    feature map unchanged. ``coord_frequencies`` adds the position itself: the same shift changes it. The
    default adds no parameter (the released layout)."""
    from training.tiny import BACKEND_KWARGS

    def make(**kw) -> BackEnd:
        torch.manual_seed(0)
        return BackEnd(in_dim=32, out_dim=32, token_dim=32, depth=2, voxel_size=0.25, k_neighbors=4,
                       interp_v2=True, ptv3=BACKEND_KWARGS["ptv3"], **kw).eval()  # fmt: skip

    plain, coords = make(), make(coord_frequencies=4)
    assert not any(k.startswith("coord_embed") for k in plain.state_dict())
    assert set(coords.state_dict()) - set(plain.state_dict()) == {
        "coord_embed.proj.weight",
        "coord_embed.proj.bias",
    }
    coords.load_state_dict(plain.state_dict(), strict=False)
    # a 2 x 3 patch grid of 14-pixel patches: the 4 x 6 point grid samples one constant 7 x 7 cell each
    enc, dec = torch.randn(1, 2, 6, 8), torch.randn(1, 2, 6, 24)
    cells = (torch.randint(-8, 8, (1, 2, 4, 6, 3)) + 0.5) * 0.25
    pts = cells.repeat_interleave(7, 2).repeat_interleave(7, 3)
    shift = torch.tensor([2.0, -1.0, 0.5])
    with torch.no_grad():
        a, b = plain.voxel_feature_map(enc, dec, pts), plain.voxel_feature_map(enc, dec, pts + shift)
        assert torch.allclose(a, b, atol=1e-5 * a.abs().max())
        c, d = coords.voxel_feature_map(enc, dec, pts), coords.voxel_feature_map(enc, dec, pts + shift)
        assert (c - d).abs().max() > 1e-2 * c.abs().max()
    with pytest.raises(Exception, match="coord_frequencies"):
        make(coord_frequencies=-1)
