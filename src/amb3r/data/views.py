"""From a chunk to a training sample: view selection by pose distance, crops, jitter, normalised GT."""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from amb3r.errors import DataError

from .shards import RawChunk
from .transforms import (
    ROT_CW,
    color_jitter,
    crop_resize_to,
    depth_to_world_points,
    fit_to_bucket,
    normalize_gt,
)

# the reference's six training resolutions (W, H): width 518, all sides multiples of 14
PAPER_RESOLUTIONS = ((518, 392), (518, 336), (518, 294), (518, 266), (518, 210), (518, 154))


# (where, target) pairs already warned about in this process: one warning each, not one per frame
_UPSAMPLED: set[tuple[str, int, int]] = set()


def _warn_if_fit_upsamples(source: str, meta: dict, hw: tuple[int, int], width: int, height: int) -> None:
    """A frame stored for its training buckets (``fit``) and read at a size outside them, larger than
    it was stored for: it is upsampled (the original might not have been). Warn once per folder of
    shards and size."""
    fit = {tuple(map(int, r)) for r in meta["fit"]}
    if (width, height) in fit or (height, width) in fit:
        return  # a bucket it was stored for: upsampled only where the original was as small
    h, w = hw
    if min(max(width / w, height / h), max(height / w, width / h)) <= 1 + 1e-6:
        return
    where = os.path.dirname(source) or source
    if (where, width, height) not in _UPSAMPLED:
        _UPSAMPLED.add((where, width, height))
        buckets = ", ".join(f"{a}x{b}" for a, b in sorted(fit))
        warnings.warn(f"{where}: frames stored with fit= for {buckets} ({w}x{h}) are upsampled to read at "
                      f"{width}x{height}; convert without fit= (or with this size) to train at it",
                      stacklevel=3)  # fmt: skip


def scene_pose_distances(poses: np.ndarray, row: int | None = None) -> np.ndarray:
    """Reference ranking distance ``(S, S)``: rotation angle [deg] / 180 + ‖c_i − c_j‖ with camera centres
    divided by their mean norm (docs/reference.md Training §2.3 step 1). ``poses (S, 4, 4)``
    camera-to-world. With ``row``, only that frame's distances to all frames, ``(1, S)`` (what view
    sampling needs)."""
    from amb3r.geometry.pose_distance import pose_distance_matrix

    p = torch.tensor(np.asarray(poses, dtype=np.float64)[:, :3, :4])
    norm = p[:, :, 3].norm(dim=-1).mean()
    if float(norm) > 1e-9:
        p[:, :, 3] = p[:, :, 3] / norm
    q = p if row is None else p[row : row + 1]
    return pose_distance_matrix(q, p, lambda_t=1.0).numpy()


def sample_views(
    poses: np.ndarray,
    n_views: int,
    rng: np.random.Generator,
    k_nearest: int = 256,
    min_distance: float = 0.0,
    ref_from: range | None = None,
) -> list[int]:
    """Reference frame uniformly at random, then ``n_views - 1`` frames drawn uniformly from its
    ``k_nearest`` nearest frames by pose distance (without replacement when possible; frames closer than
    ``min_distance`` to the reference are treated as duplicates and avoided). Reference first.

    ``poses (N, 4, 4)``: all frames that may be drawn (a whole scene); ``ref_from``: the indices the
    reference is drawn from (a sample's chunk of that scene), all frames when None."""
    finite = np.isfinite(poses.reshape(len(poses), -1)).all(-1)
    ok = np.flatnonzero(finite)
    refs = ok if ref_from is None else np.asarray(ref_from, dtype=np.int64)[finite[list(ref_from)]]
    if len(refs) == 0:
        raise DataError("chunk has no finite pose")
    ref = int(rng.choice(refs))
    if n_views == 1:
        return [ref]
    row = scene_pose_distances(poses[ok], int(np.flatnonzero(ok == ref)[0]))[0]
    order = ok[np.argsort(row, kind="stable")]
    dist = np.sort(row, kind="stable")
    cand = [int(i) for i, dd in zip(order, dist) if i != ref and dd >= min_distance][:k_nearest]
    if not cand:
        cand = [int(i) for i in order if i != ref][:k_nearest] or [ref]
    replace = len(cand) < n_views - 1
    others = rng.choice(cand, size=n_views - 1, replace=replace)
    return [ref] + [int(i) for i in others]


@dataclass
class SampleConfig:
    """What a training sample looks like (see conf/data/*.yaml)."""

    k_nearest: int = 256
    min_pose_distance: float = 0.0
    depth_percentile: float | None = None  # e.g. 98: cut depths above this percentile (all pixels)
    jitter_p: float = 0.0  # colour jitter probability (reference default: off)
    jitter: tuple = (0.5, 0.5, 0.5, 0.1)  # brightness, contrast, saturation, hue
    grayscale_p: float = 0.0
    min_valid_fraction: float = 0.01  # the reference frame needs this fraction of valid depth
    # reference step 8: portrait frames (and nearly square ones with p 0.5) are fitted to the portrait
    # bucket and turned to landscape, with K and the pose updated exactly
    rotate_portrait: bool = True


def build_sample(
    chunk: RawChunk,
    n_views: int,
    size: tuple[int, int],
    rng: np.random.Generator,
    cfg: SampleConfig | None = None,
    dry: bool = False,
    uint8_images: bool = False,
    defer_gt: bool = False,
) -> dict | None:
    """A training sample of ``n_views`` frames at ``size = (W, H)``: the reference frame from ``chunk``,
    the others from the pose-nearest frames of its whole scene (``chunk.scene``; format 1: the chunk).

    ``dry``: do everything that draws from ``rng`` or can fail (decode, crop, jitter, the validity check)
    but not the ground truth and tensors, and return None: replaying a stream (mid-epoch resume) keeps
    ``rng`` and the retries exactly as in the original run.

    ``uint8_images``: ``images`` as uint8 (4x fewer bytes to hand from a loader worker to the training
    process and to the device, which converts them with :func:`float_images`). ``defer_gt``: instead of
    the ground truth, what it is made of: ``depth_m (S, H, W)`` metres, ``pose_c0 (S, 4, 4)`` float64
    camera-to-camera-0; :func:`complete_ground_truth` (on the device) makes the same ground truth from them,
    and the points, 2.5x the depth's bytes, never cross between processes.

    Returns tensors ``images (S, 3, H, W)`` in [0, 1]; normalised GT in frame 0's camera: ``depth (S, H, W)``,
    ``world_points (S, H, W, 3)``, ``extrinsics (S, 3, 4)``, ``pose (S, 4, 4)``; ``valid_mask (S, H, W)``,
    ``intrinsics (S, 3, 3)``, ``scale`` (metres per unit), ``metric`` (bool tensor); and metadata
    ``key``, ``dataset``, ``scene``, ``scene_type``, ``frame_ids``.
    """
    cfg = cfg or SampleConfig()
    W, H = size
    # format 2: the reference frame comes from this chunk, the others from the whole scene (as the
    # reference; docs/data_format.md "Samples"); a format 1 chunk is its own scene
    src = chunk.scene if chunk.scene is not None else chunk
    refs = range(chunk.scene_offset, chunk.scene_offset + len(chunk)) if chunk.scene is not None else None
    idx = sample_views(src.poses, n_views, rng, cfg.k_nearest, cfg.min_pose_distance, refs)
    imgs, depths, Ks, rotated = [], [], [], []
    for i in idx:
        meta = src.frame_meta(i)
        rgb, depth = src.rgb(i), src.depth(i)
        # a mask already applied to the stored depth (the writer checked) need not be decoded
        mask = None if meta.get("mask_in_depth") else src.mask(i)
        # the decoders return fresh float32 arrays: clean them in place (no per-frame copies)
        depth = np.asarray(depth, dtype=np.float32)
        if not depth.flags.writeable:
            depth = depth.copy()
        if meta.get("depth_format") != "png16":  # 16-bit PNG depth decodes to finite values >= 0
            depth[~(np.isfinite(depth) & (depth > 0))] = 0
        if mask is not None:
            depth[~mask] = 0
        if cfg.depth_percentile is not None and (depth > 0).any():
            # over all pixels, invalid zeros included, as the reference (docs/training.md, deviations)
            depth[depth > np.percentile(depth, cfg.depth_percentile)] = 0
        centred = "fit" in meta  # stored as centred crops (amb3r.data.shards.fit_chunk)
        if centred:
            _warn_if_fit_upsamples(getattr(chunk, "source", "") or chunk.key, meta, depth.shape, W, H)
        if cfg.rotate_portrait:
            rgb, depth, _, K, turned = fit_to_bucket(rgb, depth, None, src.intrinsics[i], W, H, rng, centred)
        else:
            crop = crop_resize_to(rgb, depth, None, src.intrinsics[i], W, H, centred)
            (rgb, depth, _, K), turned = crop, False
        rotated.append(turned)
        if cfg.jitter_p > 0 or cfg.grayscale_p > 0:
            b, c, s, h = cfg.jitter
            rgb = color_jitter(rgb, rng, b, c, s, h, cfg.jitter_p, cfg.grayscale_p)
        imgs.append(rgb)
        depths.append(depth)
        Ks.append(K)
    depth = torch.from_numpy(np.stack(depths))
    valid = depth > 0
    if valid[0].float().mean() < cfg.min_valid_fraction:
        raise DataError(f"{chunk.key}: reference frame {idx[0]} has too little valid depth")
    if dry:
        return None
    K = torch.from_numpy(np.stack(Ks))
    # points straight into frame 0's camera (float64 4x4 products, float32 points): exact enough and no
    # large world coordinates in float32 (driving scenes are hundreds of metres from their origin)
    poses = src.poses[idx].copy()
    for j, turned in enumerate(rotated):  # a frame turned to landscape: its camera turned about z
        if turned:
            poses[j, :3, :3] = poses[j, :3, :3] @ ROT_CW.T
    pose_w = torch.from_numpy(poses)
    pose = torch.linalg.inv(pose_w[0]) @ pose_w  # camera-to-camera-0
    pose[0] = torch.eye(4, dtype=pose.dtype)  # exactly (lets normalize_gt skip re-expressing the points)
    gt = {"depth_m": depth, "pose_c0": pose} if defer_gt else sample_ground_truth(depth, K, pose, valid)
    images = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2)
    return {
        "images": images if uint8_images else float_images(images),
        **gt,
        "valid_mask": valid,
        "intrinsics": K.float(),
        "metric": torch.tensor(bool(chunk.meta.get("metric", True))),
        "key": chunk.key,
        "dataset": chunk.meta["dataset"],
        "scene": chunk.meta["scene"],
        "scene_type": chunk.meta["scene_type"],
        "frame_ids": [src.frame_ids[i] for i in idx],
    }


def sample_ground_truth(
    depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor, valid: torch.Tensor
) -> dict[str, torch.Tensor]:
    """A sample's normalised ground truth (:func:`amb3r.data.transforms.normalize_gt`) from its depth
    ``(S, H, W)`` in metres, intrinsics ``(S, 3, 3)``, camera-to-camera-0 ``pose (S, 4, 4)`` and ``valid``."""
    return normalize_gt(pose, depth_to_world_points(depth, K, pose), depth, valid)


def complete_ground_truth(batch: dict) -> dict:
    """A batch of :func:`build_sample` ``(defer_gt=True)`` samples completed in place with the ground truth
    that ``build_sample`` would have made (same functions, sample by sample), where the batch is (the
    GPU in a GPU run); other batches are returned unchanged."""
    if "depth_m" not in batch:
        return batch
    depth, pose = batch.pop("depth_m"), batch.pop("pose_c0")
    gts = [sample_ground_truth(depth[b], batch["intrinsics"][b], pose[b], batch["valid_mask"][b])
           for b in range(len(depth))]  # fmt: skip
    for k in gts[0]:
        batch[k] = torch.stack([g[k] for g in gts])
    return batch


def float_images(images: torch.Tensor) -> torch.Tensor:
    """uint8 images (any shape) as float32 in [0, 1] (one float copy); float images pass through."""
    if images.dtype != torch.uint8:
        return images
    return images.float().div_(255.0)


def collate(samples: list[dict]) -> dict:
    """Stack samples of equal frame count and size; metadata stays as lists."""
    out = {}
    for k, v in samples[0].items():
        if isinstance(v, torch.Tensor):
            # one sample: a view with a batch axis, not a copy
            out[k] = v.unsqueeze(0) if len(samples) == 1 else torch.stack([s[k] for s in samples])
        else:
            out[k] = [s[k] for s in samples]
    return out
