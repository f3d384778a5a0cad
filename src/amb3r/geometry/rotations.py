"""Rotations: quaternion <-> matrix (VGGT's convention), geodesic angles, slerp, transform averaging.

Quaternions are scalar-last ``(x, y, z, w)``. ``matrix_to_quaternion`` follows VGGT's (PyTorch3D-derived)
branch choice, so that encoded poses agree with VGGT's to the last bits: of the four candidate
quaternions (one per largest diagonal term) the best-conditioned one is kept, then the sign is
standardised to ``w >= 0``.

The conversions, :func:`standardize_quaternion`, :func:`quaternion_multiply` and :func:`rotation_angle`
take NumPy arrays as well as tensors (same lines, :mod:`._namespace`): the trajectory and COLMAP files
use them without importing torch; the torch results are unchanged by that.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from amb3r.errors import InputError
from amb3r.geometry._namespace import array_namespace, take_along_axis

if TYPE_CHECKING:
    import torch

__all__ = [
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "standardize_quaternion",
    "quaternion_multiply",
    "rotation_angle",
    "rotation_magnitude",
    "slerp",
    "average_quaternions",
    "average_transforms",
]

Array = Any  # np.ndarray or torch.Tensor (the output has the input's type)


def _check_last(x: Array, shape: tuple[int, ...], name: str, where: str) -> None:
    if x.ndim < len(shape) or tuple(x.shape[x.ndim - len(shape) :]) != shape:
        raise InputError(
            f"{where}: {name} must have shape (..., {', '.join(map(str, shape))}), "
            f"got {tuple(x.shape)}; pass an array with those trailing dimensions"
        )


def quaternion_to_matrix(quaternions: Array) -> Array:
    """Rotation matrices of quaternions, scalar-last (NumPy or torch).

    A non-unit quaternion is implicitly normalised (the formula uses ``s = 2 / |q|^2``), which is
    how VGGT decodes its (unnormalised) predicted quaternions.

    Args:
        quaternions: ``(..., 4)`` as ``(x, y, z, w)``.

    Returns:
        ``(..., 3, 3)`` rotation matrices.
    """
    xp = array_namespace(quaternions, "quaternion_to_matrix")
    _check_last(quaternions, (4,), "quaternions", "quaternion_to_matrix")
    x, y, z, w = (quaternions[..., i] for i in range(4))
    s = 2.0 / (quaternions * quaternions).sum(-1)
    m = xp.stack(
        (
            1 - s * (y * y + z * z),
            s * (x * y - z * w),
            s * (x * z + y * w),
            s * (x * y + z * w),
            1 - s * (x * x + z * z),
            s * (y * z - x * w),
            s * (x * z - y * w),
            s * (y * z + x * w),
            1 - s * (x * x + y * y),
        ),
        -1,
    )
    return m.reshape(tuple(quaternions.shape[:-1]) + (3, 3))


def _sqrt_positive_part(xp: Any, x: Array) -> Array:
    # sqrt(max(0, x)) with a zero (not NaN/inf) gradient where x <= 0
    positive = x > 0
    root = xp.sqrt(xp.where(positive, x, xp.ones_like(x)))
    return xp.where(positive, root, xp.zeros_like(x))


def standardize_quaternion(quaternions: Array) -> Array:
    """The representative with a non-negative real part: ``q`` if ``w >= 0`` else ``-q``. ``(..., 4)``."""
    xp = array_namespace(quaternions, "standardize_quaternion")
    return xp.where(quaternions[..., 3:4] < 0, -quaternions, quaternions)


def matrix_to_quaternion(matrix: Array, normalize: bool = False) -> Array:
    """Unit quaternions ``(x, y, z, w)`` with ``w >= 0`` of rotation matrices (NumPy or torch).

    Args:
        matrix: ``(..., 3, 3)`` rotation matrices.
        normalize: divide by the norm (a matrix that is orthonormal only to float32 precision, such
            as a predicted pose, gives a quaternion of norm 1 ± 1e-7 otherwise; files want unit ones).

    Returns:
        ``(..., 4)`` scalar-last quaternions, standardised to ``w >= 0``.
    """
    xp = array_namespace(matrix, "matrix_to_quaternion")
    _check_last(matrix, (3, 3), "matrix", "matrix_to_quaternion")
    batch = tuple(matrix.shape[:-2])
    flat = matrix.reshape(batch + (9,))
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = (flat[..., i] for i in range(9))
    # 4|w|, 4|x|, 4|y|, 4|z| squared, up to the factor: the diagonal combinations
    q_abs = _sqrt_positive_part(
        xp,
        xp.stack(
            [
                1.0 + m00 + m11 + m22,
                1.0 + m00 - m11 - m22,
                1.0 - m00 + m11 - m22,
                1.0 - m00 - m11 + m22,
            ],
            -1,
        ),
    )
    # row k: the quaternion (w, x, y, z) multiplied by 4 * component k
    cand = xp.stack(
        [
            xp.stack([q_abs[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01], -1),
            xp.stack([m21 - m12, q_abs[..., 1] ** 2, m10 + m01, m02 + m20], -1),
            xp.stack([m02 - m20, m10 + m01, q_abs[..., 2] ** 2, m12 + m21], -1),
            xp.stack([m10 - m01, m20 + m02, m21 + m12, q_abs[..., 3] ** 2], -1),
        ],
        -2,
    )
    denom = q_abs[..., None]
    cand = cand / (2.0 * xp.maximum(denom, xp.full_like(denom, 0.1)))
    # keep the best-conditioned candidate (largest denominator); first index wins ties, as argmax does
    best = q_abs.argmax(-1)
    index = xp.broadcast_to(best[..., None, None], batch + (1, 4))
    wxyz = take_along_axis(xp, cand, index, -2)[..., 0, :]
    quat = standardize_quaternion(wxyz[..., [1, 2, 3, 0]])
    return quat / (quat * quat).sum(-1, keepdims=True) ** 0.5 if normalize else quat


def quaternion_multiply(a: Array, b: Array) -> Array:
    """Hamilton product ``a * b`` of scalar-last quaternions ``(..., 4)`` (broadcasting; NumPy or torch)."""
    xp = array_namespace(a, "quaternion_multiply")
    ax, ay, az, aw = (a[..., i] for i in range(4))
    bx, by, bz, bw = (b[..., i] for i in range(4))
    return xp.stack(
        (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        -1,
    )


def rotation_angle(r_a: Array, r_b: Array, degrees: bool = False) -> Array:
    """Geodesic angle between rotations, ``arccos(clip((trace(R_a^T R_b) - 1) / 2, -1, 1))``.

    Args:
        r_a, r_b: ``(..., 3, 3)`` rotation matrices (broadcasting leading dims); a ``(..., 3, 4)`` or
            ``(..., 4, 4)`` transform is accepted and its rotation block used.
        degrees: return degrees instead of radians.

    Returns:
        ``(...)`` angles in ``[0, pi]`` (or ``[0, 180]``).
    """
    xp = array_namespace(r_a, "rotation_angle")
    r_a = r_a[..., :3, :3]
    r_b = r_b[..., :3, :3]
    rel = xp.swapaxes(r_a, -1, -2) @ r_b
    cos = xp.clip(((rel[..., 0, 0] + rel[..., 1, 1] + rel[..., 2, 2]) - 1.0) / 2.0, -1.0, 1.0)
    ang = xp.arccos(cos)
    return xp.rad2deg(ang) if degrees else ang


def rotation_magnitude(matrix: Array, degrees: bool = False) -> Array:
    """Angle of rotations ``(..., 3, 3)`` as ``atan2(|v|, trace - 1)`` with ``v`` the skew part
    ``(R21 - R12, R02 - R20, R10 - R01)`` (``|v| = 2 sin θ``, ``trace - 1 = 2 cos θ``): accurate near 0
    and near π, where the arccos of the trace is not (evo's ``so3_log_angle`` accuracy). NumPy or torch.
    """
    xp = array_namespace(matrix, "rotation_magnitude")
    _check_last(matrix, (3, 3), "matrix", "rotation_magnitude")
    m = matrix
    v = xp.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1)
    ang = xp.arctan2(xp.sqrt((v * v).sum(-1)), m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2] - 1.0)
    return xp.rad2deg(ang) if degrees else ang


def slerp(q0: torch.Tensor, q1: torch.Tensor, t: torch.Tensor | float) -> torch.Tensor:
    """Spherical linear interpolation of unit quaternions along the shorter arc.

    Args:
        q0, q1: ``(..., 4)`` unit quaternions (scalar-last, broadcasting).
        t: interpolation parameter, a number or a tensor broadcastable to ``(...)``; 0 gives ``q0``,
            1 gives ``q1`` (or ``-q1``, the same rotation, when ``q0 . q1 < 0``).

    Returns:
        ``(..., 4)`` unit quaternions.
    """
    import torch

    t = torch.as_tensor(t, dtype=q0.dtype, device=q0.device)[..., None]
    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)  # shorter arc
    dot = dot.abs().clamp(max=1.0)
    theta = torch.acos(dot)
    sin = torch.sin(theta)
    near = sin < 1e-6
    safe_sin = torch.where(near, torch.ones_like(sin), sin)
    w0 = torch.where(near, 1.0 - t, torch.sin((1.0 - t) * theta) / safe_sin)
    w1 = torch.where(near, t, torch.sin(t * theta) / safe_sin)
    out = w0 * q0 + w1 * q1
    return out / out.norm(dim=-1, keepdim=True)


def average_quaternions(quaternions: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Normalised weighted linear quaternion mean (the VO's fusion rule).

    Each quaternion is sign-flipped to the hemisphere of the first one, the weighted sum taken and
    renormalised. ``weights`` are used as given (normalise them first if needed).

    Args:
        quaternions: ``(..., N, 4)`` unit quaternions.
        weights: ``(..., N)``.

    Returns:
        ``(..., 4)`` unit quaternion.
    """
    import torch

    dots = (quaternions * quaternions[..., :1, :]).sum(-1, keepdim=True)
    q = torch.where(dots < 0, -quaternions, quaternions)
    mean = (weights[..., None] * q).sum(-2)
    return mean / mean.norm(dim=-1, keepdim=True)


def average_transforms(transforms: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Confidence-weighted mean of rigid transforms (AMB3R's ``average_transforms_with_weights``).

    Weights are normalised to sum 1 (all zero: uniform). Translation = weighted mean of the
    translations; rotation = normalised weighted linear mean of the quaternions after flipping each
    into the first quaternion's hemisphere.

    Args:
        transforms: ``(..., N, 4, 4)`` (or ``(..., N, 3, 4)``) rigid transforms.
        weights: ``(..., N)`` non-negative weights.

    Returns:
        ``(..., 4, 4)`` rigid transform.
    """
    import torch

    if transforms.shape[-2:] not in ((4, 4), (3, 4)):
        raise InputError(
            f"average_transforms: transforms must be (..., N, 4, 4) or (..., N, 3, 4), got "
            f"{tuple(transforms.shape)}"
        )
    weights = weights.to(transforms.dtype)
    if weights.shape != transforms.shape[:-2]:
        raise InputError(
            f"average_transforms: weights must have shape {tuple(transforms.shape[:-2])} "
            f"(one per transform), got {tuple(weights.shape)}"
        )
    total = weights.sum(-1, keepdim=True)
    uniform = torch.full_like(weights, 1.0 / weights.shape[-1])
    w = torch.where(total == 0, uniform, weights / torch.where(total == 0, torch.ones_like(total), total))
    t = (w[..., None] * transforms[..., :3, 3]).sum(-2)
    q = average_quaternions(matrix_to_quaternion(transforms[..., :3, :3]), w)
    out = torch.zeros(transforms.shape[:-3] + (4, 4), dtype=transforms.dtype, device=transforms.device)
    out[..., :3, :3] = quaternion_to_matrix(q)
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out
