"""The back-end's point input: the front-end's prediction (the model) or, as an oracle diagnostic, the
batch's ground truth (``BackendModule(backend_input="ground_truth")``, ``AMB3R.forward(backend_points=)``)."""

from __future__ import annotations

import pytest
import torch

from amb3r.errors import InputError
from amb3r.training import BackendModule
from amb3r.training.modules import ground_truth_backend_points
from training.tiny import make_amb3r


def _module(backend_input: str) -> BackendModule:
    return BackendModule(make_amb3r(), frontend_precision=None, log_frontend_loss=False,
                         backend_input=backend_input)  # fmt: skip


def _spy_points(model) -> list[torch.Tensor]:
    """Record the point map every back-end pass voxelises."""
    seen: list[torch.Tensor] = []
    real = model.backend.voxel_feature_map

    def spy(enc, dec, world_points, order_perms=None):
        seen.append(world_points.detach().clone())
        return real(enc, dec, world_points, order_perms)

    model.backend.voxel_feature_map = spy
    return seen


def _partly_invalid(batch: dict) -> dict:
    valid = batch["valid_mask"].clone().to(torch.bool)
    valid[:, :, :7] = False  # the top rows of every frame: the prediction must fill them
    return {**batch, "valid_mask": valid}


def test_ground_truth_input_is_the_valid_ground_truth_and_the_prediction_elsewhere(batch) -> None:
    batch = _partly_invalid(batch)
    module = _module("ground_truth")
    seen = _spy_points(module.model)
    with torch.no_grad():
        preds = module(batch["images"], batch)
    m = batch["valid_mask"][..., None].expand_as(seen[0])
    assert m.any() and (~m).any()
    assert torch.equal(seen[0][m], batch["world_points"][m])
    assert torch.equal(seen[0][~m], preds[0]["world_points"][~m])
    assert not torch.equal(preds[0]["world_points"][m], batch["world_points"][m])  # a real substitution
    # the training step and validation take the same input
    seen.clear()
    module.compute_loss(batch)
    module.validation_predictions(batch)
    assert len(seen) == 2 and all(torch.equal(s[m], batch["world_points"][m]) for s in seen)


def test_prediction_input_is_the_front_end_point_map(batch) -> None:
    module = _module("prediction")
    seen = _spy_points(module.model)
    with torch.no_grad():
        preds = module(batch["images"], batch)
    assert torch.equal(seen[0], preds[0]["world_points"])


def test_the_input_reaches_the_back_end_prediction(batch) -> None:
    """With non-zero injections the back-end's prediction depends on which points it voxelised; the
    front-end's prediction #0 does not."""
    model = make_amb3r().eval()
    gen = torch.Generator().manual_seed(3)
    for block in [model.backend.zero_conv, *model.backend.zero_conv_layers]:
        block.conv2.weight.data = 0.3 * torch.randn(block.conv2.weight.shape, generator=gen)
    with torch.no_grad():
        own = model(batch["images"], metric_scale=False)
        oracle = model(batch["images"], metric_scale=False, backend_points=ground_truth_backend_points(batch))
    assert torch.equal(own[0]["depth"], oracle[0]["depth"])
    assert (own[1]["depth"] - oracle[1]["depth"]).abs().max() > 1e-4


def test_bad_backend_input_is_refused() -> None:
    with pytest.raises(InputError, match="backend_input"):
        _module("gt")
    with pytest.raises(InputError, match="ground truth"):
        _module("ground_truth")(torch.zeros(1, 2, 3, 28, 28))
