"""Umeyama (Kabsch with scale) least-squares similarity, written once for NumPy and torch.

:func:`umeyama_solve` uses only operations that NumPy (>= 2) and torch share and picks the namespace
from the input type, so the torch-free trajectory metrics (:func:`amb3r.metrics.trajectory.umeyama`:
float64 NumPy, evo's numbers) and the batched, masked torch :func:`amb3r.geometry.alignment.umeyama_alignment`
run the same lines. torch is never imported here for NumPy input (the ATE tool starts without it).

The solve is Umeyama (1991) as evo writes it: ``C = sum_i w_i (y_i - mu_y)(x_i - mu_x)^T / sum_i w_i``
with SVD ``C = U D V^T``; ``R = U S V^T`` with ``S = diag(1, 1, sign(det U det V))`` (proper rotations
only); ``s = tr(D S) / sigma_x^2``; ``t = mu_y - s R mu_x``.
"""

from __future__ import annotations

from typing import Any

from amb3r.geometry._namespace import array_namespace

__all__ = ["umeyama_solve"]


def umeyama_solve(
    src: Any,
    tgt: Any,
    weights: Any | None = None,
    scale: float | Any | None = None,
    min_scale: float | None = None,
) -> tuple[Any, Any, Any, Any]:
    """Least-squares similarity ``tgt ≈ s R src + t`` per batch element, NumPy or torch in and out.

    No checks: the wrappers validate shapes, point counts, finiteness and rank.

    Args:
        src, tgt: ``(..., N, 3)`` finite points, both ``np.ndarray`` or both ``torch.Tensor`` of one dtype.
        weights: ``(..., N)`` non-negative weights with a positive sum (``None``: plain means, as evo).
        scale: ``None`` estimates ``s``; a number or ``(...)`` array of the input's type fixes it.
        min_scale: lower clamp of the *estimated* scale (``None``: no clamp).

    Returns:
        ``R (..., 3, 3)``, ``t (..., 3)``, ``s (...)`` and ``D (..., 3)``, the singular values of the
        (weighted mean) cross-covariance ``C``, descending (for rank checks).
    """
    xp = array_namespace(src, "umeyama_solve")
    if weights is None:
        mu_s, mu_t = src.mean(-2), tgt.mean(-2)
        ds, dt = src - mu_s[..., None, :], tgt - mu_t[..., None, :]
        n = src.shape[-2]
        cov = dt.mT @ ds / n  # (..., 3, 3)
        var = (ds * ds).sum((-1, -2)) / n
    else:
        wsum = weights.sum(-1)
        w = weights[..., None]
        mu_s = (w * src).sum(-2) / wsum[..., None]
        mu_t = (w * tgt).sum(-2) / wsum[..., None]
        ds, dt = src - mu_s[..., None, :], tgt - mu_t[..., None, :]
        cov = (w * dt).mT @ ds / wsum[..., None, None]
        var = (w * ds * ds).sum((-1, -2)) / wsum
    u, d, vt = xp.linalg.svd(cov)
    sign = xp.ones_like(d)
    sign[..., 2] = xp.where(xp.linalg.det(u) * xp.linalg.det(vt) < 0, -1.0, 1.0)  # no reflection
    rot = (u * sign[..., None, :]) @ vt
    if scale is None:
        s = (d * sign).sum(-1) / var
        if min_scale is not None:
            s = xp.where(s < min_scale, min_scale, s)
    else:
        s = xp.zeros_like(var) + scale
    trans = mu_t - ((s[..., None, None] * rot) @ mu_s[..., None])[..., 0]
    return rot, trans, s, d
