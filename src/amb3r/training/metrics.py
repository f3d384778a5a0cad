"""Validation metrics of a prediction dict against a batch (per sample, then averaged).

Computed with the evaluation package's functions (:mod:`amb3r.metrics`):

* ``abs_rel``, ``delta_1_25`` — depth after one median scale per sequence (the video-depth protocol);
* ``pointmap_err`` — mean Euclidean error of the point map (in frame 0's camera, normalised GT units)
  after the median-of-norms scale;
* ``auc_30`` — camera AUC@30 (mAA) over all frame pairs (needs >= 2 frames);
* ``metric_scale_err`` — where the prediction has a metric scale and the sample is metric:
  ``|median(d_pred_metric / d_gt_metric) - 1|`` over valid pixels (0 = perfect metric scale).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from amb3r.metrics import camera_pose_metrics, median_norm_scale, videodepth_metrics

__all__ = ["METRIC_NAMES", "sample_metrics", "batch_metrics", "median_normalised_l1", "relative_change_avg"]

METRIC_NAMES = ("abs_rel", "delta_1_25", "pointmap_err", "auc_30", "metric_scale_err")
# the smallest baseline mean a relative change is reported against (the study's and the demo's tables):
# below an AUC@30 of 0.01 the camera has failed (turntables: ~1e-4) and 1e-4 -> 3e-4 would read +200 %
RELATIVE_CHANGE_MIN_BASE = {"auc_30": 0.01}


def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().float().cpu().numpy().astype(np.float64)


def sample_metrics(pred: Mapping[str, Any], batch: Mapping[str, Any], b: int) -> dict[str, float]:
    """Metrics of sample ``b`` (see the module docstring); NaN where not defined."""
    mask = _np(batch["valid_mask"][b]) > 0
    gt_depth = _np(batch["depth"][b]) * mask
    depth = _np(pred["depth"][b][..., 0])
    out = {k: math.nan for k in METRIC_NAMES}
    if mask.any():
        d = videodepth_metrics(depth, gt_depth)
        out["abs_rel"], out["delta_1_25"] = d["abs_rel"], d["delta_1.25"]
        p, g = _np(pred["world_points"][b])[mask], _np(batch["world_points"][b])[mask]
        p, _ = median_norm_scale(p, g)
        out["pointmap_err"] = float(np.linalg.norm(p - g, axis=-1).mean())
    if mask.shape[0] >= 2 and "pose" in pred:
        out["auc_30"] = camera_pose_metrics(_np(pred["pose"][b]), _np(batch["pose"][b]))["mAA_30"]
    metric = batch.get("metric")
    is_metric = True if metric is None else bool(metric[b])
    if "metric_scale" in pred and "scale" in batch and is_metric and mask.any():
        s = float(pred["metric_scale"][b])
        sigma = float(batch["scale"][b])
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.median((depth[mask] * s) / (gt_depth[mask] * sigma))
        out["metric_scale_err"] = float(abs(ratio - 1.0))
    return out


def batch_metrics(pred: Mapping[str, Any], batch: Mapping[str, Any]) -> list[dict[str, float]]:
    """:func:`sample_metrics` of every sample of the batch."""
    return [sample_metrics(pred, batch, b) for b in range(batch["valid_mask"].shape[0])]


def median_normalised_l1(pred: Mapping[str, Any], batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
    """Per-sample L1 errors after dividing prediction and GT by their own medians (the reference's
    training-time refinement metrics): ``depth`` (medians of the depths over the valid pixels of all
    frames) and ``points`` (medians of the point norms; error over x, y, z).

    Returns:
        ``depth (B,)`` and ``points (B,)``; NaN for a sample without valid pixels.
    """
    mask = batch["valid_mask"].to(torch.bool)
    B = mask.shape[0]
    out = {"depth": torch.full((B,), math.nan), "points": torch.full((B,), math.nan)}
    for b in range(B):
        m = mask[b]
        if not bool(m.any()):
            continue
        d, gd = pred["depth"][b][..., 0][m].float(), batch["depth"][b][m].float()
        p, gp = pred["world_points"][b][m].float(), batch["world_points"][b][m].float()
        d, gd = d / d.median().clamp_min(1e-8), gd / gd.median().clamp_min(1e-8)
        p, gp = p / p.norm(dim=-1).median().clamp_min(1e-8), gp / gp.norm(dim=-1).median().clamp_min(1e-8)
        out["depth"][b] = (d - gd).abs().mean().detach().cpu()
        out["points"][b] = (p - gp).abs().mean().detach().cpu()
    return out


def relative_change_avg(sums: Mapping[str, float]) -> float:
    """The reference's checkpoint-selection metric ``loss_relative_avg``: the mean over depth, points and
    camera of ``(L_backend - L_frontend) / L_frontend``, each ``L`` summed over the validation set
    (keys ``{depth,points,camera}_{frontend,backend}``). Lower is better; 0 = no change."""
    parts = []
    for key in ("depth", "points", "camera"):
        front, back = float(sums[f"{key}_frontend"]), float(sums[f"{key}_backend"])
        parts.append((back - front) / front if front > 0 else math.nan)
    return float(np.mean(parts))
