"""Per-frame geometry-aware image transforms and ground-truth normalisation.

Pixel convention: integer pixel indices ``(u, v)`` are pixel centres (as :mod:`amb3r.geometry.camera`);
the intrinsics and the depth follow each crop and resize through :class:`~amb3r.geometry.camera.PixelMap`
(a crop at ``(left, top)`` shifts the principal point by ``(-left, -top)``; a resize by ``(s_x, s_y)``
maps ``f -> s f`` and ``c -> s (c + 0.5) - 0.5``).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from amb3r.errors import DataError
from amb3r.geometry.camera import PixelMap, crop_intrinsics, scale_intrinsics


def crop(
    rgb: np.ndarray,
    depth: np.ndarray,
    mask: np.ndarray | None,
    K: np.ndarray,
    left: int,
    top: int,
    width: int,
    height: int,
):
    """Integer crop ``[top:top+height, left:left+width]``; returns the cropped arrays and the new K."""
    sl = (slice(top, top + height), slice(left, left + width))
    return rgb[sl], depth[sl], None if mask is None else mask[sl], crop_intrinsics(K, left, top)


def resize(
    rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray | None, K: np.ndarray, width: int, height: int
):
    """Resize to ``width x height``: RGB with Lanczos (area when shrinking a lot), depth and mask with
    pixel-centre-aligned nearest neighbour (no mixing of depths across edges). Returns arrays and new K."""
    h, w = depth.shape
    pm = PixelMap.identity(w, h).then_resize(width, height)
    interp = cv2.INTER_AREA if max(pm.ax, pm.ay) < 0.5 else cv2.INTER_LANCZOS4
    rgb = cv2.resize(rgb, (width, height), interpolation=interp)
    depth = pm.map_to_model(depth, nearest="steps")
    if mask is not None:
        mask = pm.map_to_model(mask, nearest="steps")
    return rgb, depth, mask, scale_intrinsics(K, pm.ax, pm.ay)


def centre_crop(rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray | None, K: np.ndarray):
    """Reference step 4a: the largest window centred on the principal point (RGB first brought to the
    depth map's resolution). Raises :class:`DataError` when the principal point is within 1/5 of a side
    from the border."""
    h, w = depth.shape
    if rgb.shape[:2] != (h, w):  # reference: RGB is brought to the depth map's resolution first
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA if rgb.shape[1] > w else cv2.INTER_LINEAR)
    cx, cy = K[0, 2], K[1, 2]
    half_w = min(cx + 0.5, w - 0.5 - cx)
    half_h = min(cy + 0.5, h - 0.5 - cy)
    if half_w < w / 5 or half_h < h / 5:
        raise DataError(f"principal point ({cx:.1f}, {cy:.1f}) too close to the border of a {w}x{h} image")
    left, top = int(np.ceil(cx + 0.5 - half_w - 1e-6)), int(np.ceil(cy + 0.5 - half_h - 1e-6))
    right, bottom = int(np.floor(cx + 0.5 + half_w + 1e-6)), int(np.floor(cy + 0.5 + half_h + 1e-6))
    return crop(rgb, depth, mask, K, left, top, right - left, bottom - top)


def rescale_crop(
    rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray | None, K: np.ndarray, width: int, height: int
):
    """Reference steps 4c-d: rescale by the smallest factor that makes both sides at least the target,
    then centre-crop to exactly ``width x height``."""
    h, w = depth.shape
    s = max(width / w, height / h) + 1e-8
    nw, nh = max(int(np.floor(w * s)), width), max(int(np.floor(h * s)), height)
    if (nw, nh) != (w, h):
        rgb, depth, mask, K = resize(rgb, depth, mask, K, nw, nh)
    left, top = (nw - width) // 2, (nh - height) // 2
    return crop(rgb, depth, mask, K, left, top, width, height)


def crop_resize_to(
    rgb: np.ndarray,
    depth: np.ndarray,
    mask: np.ndarray | None,
    K: np.ndarray,
    width: int,
    height: int,
    centred: bool = False,
):
    """DUSt3R-style crop/resize to exactly ``width x height`` (reference loader, steps 4a, c, d):

    a. the largest window centred on the principal point (skipped when ``centred``: a frame that is such
    a window already, as :func:`fit_frame` stores them); c. rescale by the smallest factor that makes
    both sides at least the target; d. centre-crop to the target. Intrinsics follow exactly.
    """
    if not centred:
        rgb, depth, mask, K = centre_crop(rgb, depth, mask, K)
    return rescale_crop(rgb, depth, mask, K, width, height)


# camera-new-from-camera-old of a clockwise quarter turn of the image: x' = -y, y' = x, z' = z
ROT_CW = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def rotate_to_landscape(rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray | None, K: np.ndarray):
    """Turn a frame clockwise by 90° (``np.rot90(k=-1)``): an ``H x W`` image becomes ``W x H``.

    The new pixel ``(u', v') = (H - 1 - v, u)`` sees the same ray in a camera turned about its optical
    axis, ``x_new = ROT_CW x_old``: ``fx' = fy, fy' = fx, cx' = H - 1 - cy, cy' = cx``, and a
    camera-to-world pose becomes ``pose @ [[ROT_CW.T, 0], [0, 1]]``. Depth values are unchanged.
    Returns the rotated rgb, depth, mask and K.
    """
    if abs(K[0, 1]) > 1e-9 or abs(K[1, 0]) > 1e-9:
        raise DataError(f"cannot turn a frame whose intrinsics have skew (K = {K.tolist()})")
    h = depth.shape[0]

    def rot(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.ascontiguousarray(np.rot90(a, k=-1))

    K2 = K.copy()
    K2[0, 0], K2[1, 1] = K[1, 1], K[0, 0]
    K2[0, 2], K2[1, 2] = h - 1 - K[1, 2], K[0, 2]
    return rot(rgb), rot(depth), rot(mask), K2


def fit_to_bucket(
    rgb: np.ndarray,
    depth: np.ndarray,
    mask: np.ndarray | None,
    K: np.ndarray,
    width: int,
    height: int,
    rng: np.random.Generator | None = None,
    centred: bool = False,
):
    """The reference's crop/resize with its orientation rule (docs/reference.md Training §2.3 steps 4
    and 8), to exactly ``width x height`` for a landscape target (``width > height``):

    after the centred crop, a portrait crop (H > 1.1 W) is fitted to the portrait target ``height x width``
    and then turned to landscape (:func:`rotate_to_landscape`); a nearly square crop (0.9 < H/W < 1.1) is
    treated so with probability 0.5 (``rng``; never without one). Square and portrait targets are fitted
    without turning. Returns rgb, depth, mask, K and ``rotated`` (bool): when True the caller must
    right-multiply the frame's camera-to-world rotation by ``ROT_CW.T``. ``centred``: as
    :func:`crop_resize_to`.
    """
    if not centred:
        rgb, depth, mask, K = centre_crop(rgb, depth, mask, K)
    h, w = depth.shape
    turn = False
    if width > height:
        aspect = h / w
        turn = aspect > 1.1 or (0.9 < aspect < 1.1 and rng is not None and rng.random() < 0.5)
    if not turn:
        return (*rescale_crop(rgb, depth, mask, K, width, height), False)
    rgb, depth, mask, K = rescale_crop(rgb, depth, mask, K, height, width)
    return (*rotate_to_landscape(rgb, depth, mask, K), True)


def _fit_targets(w: int, h: int, resolutions) -> list[tuple[int, int]]:
    """The ``(width, height)`` targets :func:`fit_to_bucket` / :func:`crop_resize_to` may rescale a
    centred ``w x h`` crop to for the buckets ``resolutions``: each bucket as it is and, for a landscape
    bucket and a crop that is not clearly landscape (h / w > 0.9), also turned (the portrait fit)."""
    out = []
    for W, H in resolutions:
        out.append((int(W), int(H)))
        if W > H and h / w > 0.9:
            out.append((int(H), int(W)))
    return out


def fit_frame(
    rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray | None, K: np.ndarray, resolutions
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """A frame stored at the largest size that training at the buckets ``resolutions [(W, H), ...]`` reads.

    The centred crop (:func:`centre_crop`, the loader's first step), then the rescale of
    :func:`rescale_crop` for the bucket (or its turned portrait fit) that needs the largest scale, without
    the final crop; never enlarged. Read with ``centred=True`` (:func:`crop_resize_to`,
    :func:`fit_to_bucket`; the loader does for chunks whose metadata has ``fit``), the result gives at that
    bucket exactly the pixels of reading the original (a crop, no second resampling); the other buckets
    resample it once more, from a frame at least as large as each needs. Saves the decode and resize of
    the original's extra pixels at every read. Returns rgb, depth, mask and K as :func:`crop`.
    """
    rgb, depth, mask, K = centre_crop(rgb, depth, mask, K)
    h, w = depth.shape
    targets = _fit_targets(w, h, resolutions)
    if not targets:
        return rgb, depth, mask, K
    # the scale rescale_crop applies for each target (same expression), the largest one kept
    s, (tw, th) = max((max(tw / w, th / h) + 1e-8, (tw, th)) for tw, th in targets)
    nw, nh = max(int(np.floor(w * s)), tw), max(int(np.floor(h * s)), th)
    if nw >= w or nh >= h:
        return rgb, depth, mask, K
    return resize(rgb, depth, mask, K, nw, nh)


def color_jitter(
    rgb: np.ndarray,
    rng: np.random.Generator,
    brightness: float = 0.5,
    contrast: float = 0.5,
    saturation: float = 0.5,
    hue: float = 0.1,
    p: float = 0.9,
    grayscale_p: float = 0.05,
) -> np.ndarray:
    """torchvision-like colour jitter on ``(H, W, 3)`` uint8 RGB (random order not needed here; fixed order
    brightness, contrast, saturation, hue), applied with probability ``p``; then grey w.p. ``grayscale_p``."""
    img = rgb.astype(np.float32) / 255.0
    if rng.random() < p:
        img = img * rng.uniform(1 - brightness, 1 + brightness)
        grey = img @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
        img = (img - grey.mean()) * rng.uniform(1 - contrast, 1 + contrast) + grey.mean()
        grey = (img @ np.array([0.299, 0.587, 0.114], dtype=np.float32))[..., None]
        img = (img - grey) * rng.uniform(1 - saturation, 1 + saturation) + grey
        img = np.clip(img, 0, 1)
        if hue > 0:
            hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)  # float: H in [0, 360)
            hsv[..., 0] = (hsv[..., 0] + rng.uniform(-hue, hue) * 360.0) % 360.0
            img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    if rng.random() < grayscale_p:
        img = np.repeat((img @ np.array([0.299, 0.587, 0.114], dtype=np.float32))[..., None], 3, -1)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def depth_to_world_points(depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """World points ``(S, H, W, 3)`` of depth ``(S, H, W)`` with intrinsics ``(S, 3, 3)`` and
    camera-to-world ``pose (S, 4, 4)`` (integer pixel centres), in depth's dtype.

    The camera points of :func:`amb3r.geometry.camera.depth_to_camera_points` (same operations) rotated
    and shifted frame by frame in plain element-wise passes, ``X_i = (R_i0 x + R_i1 y) + R_i2 z + t_i``:
    the order of a 3x3 ``bmm`` (the same float32 values on this CPU build), without the ``(S, H, W, 3)``
    camera-point copy and at ~3x its speed (a K = 3 matrix product runs far below memory speed)."""
    S, H, W = depth.shape
    dt = depth.dtype
    K = K.to(dt)
    R, t = pose[:, :3, :3].to(dt), pose[:, :3, 3].to(dt)
    u = torch.arange(W, dtype=dt, device=depth.device)
    v = torch.arange(H, dtype=dt, device=depth.device)[:, None]
    out = torch.empty(S, H, W, 3, dtype=dt, device=depth.device)
    for s in range(S):
        z = depth[s]
        x = (u - K[s, 0, 2]) * z / K[s, 0, 0]  # as depth_to_camera_points: (u - c) z / f
        y = (v - K[s, 1, 2]) * z / K[s, 1, 1]
        for i in range(3):
            out[s, ..., i] = (x * R[s, i, 0]).add_(y * R[s, i, 1]).add_(z * R[s, i, 2]).add_(t[s, i])
    return out


def normalize_gt(
    pose: torch.Tensor, world_points: torch.Tensor, depth: torch.Tensor, valid: torch.Tensor
) -> dict[str, torch.Tensor]:
    """VGGT-style ground truth in frame 0's camera with unit mean distance (docs/reference.md Training §3).

    Args:
        pose: ``(S, 4, 4)`` camera-to-world; world_points ``(S, H, W, 3)``; depth ``(S, H, W)``;
        valid ``(S, H, W)`` bool.

    Returns:
        ``extrinsics (S, 3, 4)`` camera-i-from-camera-0 with translations / σ, ``pose (S, 4, 4)`` its inverse,
        ``world_points (S, H, W, 3)`` in camera 0 / σ, ``depth (S, H, W)`` / σ, and ``scale`` σ (a 0-d
        tensor: metric = normalised × σ). σ = Σ‖X'‖·mask / (Σmask + 1e-3), clamped to [1e-6, 1e6];
        non-finite values become 0. Cameras are handled in float64; points and depth keep their dtype
        (σ is accumulated in float64).
    """
    pose = pose.to(torch.float64)
    E = torch.linalg.inv(pose)  # world-to-camera (S, 4, 4)
    E_rel = E @ pose[0]  # E_i · E_0^-1
    R0, t0 = E[0, :3, :3], E[0, :3, 3]
    if torch.equal(E[0], torch.eye(4, dtype=E.dtype, device=E.device)):
        X = world_points  # already in frame 0's camera (the loader's case): skip an (S, H, W, 3) product
    else:
        X = world_points @ R0.T.to(world_points.dtype) + t0.to(world_points.dtype)
    m = valid.to(X.dtype)
    x, y, z = X.unbind(-1)
    dist = (x * x).addcmul_(y, y).addcmul_(z, z).sqrt_()  # ‖X‖ at ~3x X.norm(dim=-1)'s speed (3-vectors)
    sigma = ((dist * m).sum(dtype=torch.float64) / (m.sum(dtype=torch.float64) + 1e-3)).clamp(1e-6, 1e6)
    X = X / sigma.to(X.dtype)
    ext = E_rel[:, :3, :4].clone()
    ext[:, :, 3] /= sigma
    d = depth / sigma.to(depth.dtype)

    def fix(x: torch.Tensor) -> torch.Tensor:
        # x is a fresh tensor here (a quotient or a cast), so clean it in place: no extra (S, H, W, 3) copy
        return x.to(torch.float32).nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0)

    pose_rel = torch.eye(4, dtype=torch.float64, device=ext.device).repeat(len(ext), 1, 1)
    pose_rel[:, :3, :3] = ext[:, :, :3].transpose(1, 2)
    pose_rel[:, :3, 3] = -(ext[:, :, :3].transpose(1, 2) @ ext[:, :, 3:])[..., 0]
    return {
        "extrinsics": fix(ext),
        "pose": fix(pose_rel),
        "world_points": fix(X),
        "depth": fix(d),
        "scale": sigma.to(torch.float32),
    }
