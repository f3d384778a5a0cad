"""``mode=shards``: synthetic scenes of the four types (or a chosen subset) written as training shards."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from amb3r.data.shards import Chunk, job_done, run_jobs, sample_key, write_job
from amb3r.errors import InputError

from .generate import build_sequence
from .render import SCENE_TYPES, Renderer

# scene type -> (trajectory, frame stride): hand-held paths are rendered at 30 Hz and thinned so that a
# chunk spans enough motion for view sampling
PLAN = {"indoor": ("walk", 3), "object": ("orbit", 1), "driving": ("drive", 1), "outdoor": ("walk", 3)}
DEPTH_SCALE = 1000.0  # 1 mm steps, up to 65.5 m (street and outdoor scenes reach past TUM's 13.1 m)


def scene_seed(seed: int, k: int) -> int:
    return seed * 100003 + k


def _job(args: tuple) -> dict:
    (out, name, scene_ids, seed, frames, width, height, chunk, image_format, shard_samples, types, fit,
     depth_format) = args
    if job_done(out, name):
        return write_job(out, name, [])
    torch.set_num_threads(1)

    def chunks():
        for k in scene_ids:
            stype = types[k % len(types)]
            traj, stride = PLAN[stype]
            spec = build_sequence(traj, frames * stride, scene_seed(seed, k), width, height, scene=stype)
            idx = np.arange(0, frames * stride, stride)
            r = Renderer(spec.scene, spec.K, width, height)
            views = [r.render(spec.poses[i]) for i in idx]
            scene = f"synthetic_{seed}_{k:06d}"
            for c, start in enumerate(range(0, frames, chunk)):
                sel = list(range(start, min(start + chunk, frames)))
                ch = Chunk(
                    dataset="synthetic",
                    scene=scene,
                    scene_type=stype,
                    frame_ids=[int(idx[i]) for i in sel],
                    rgb=[views[i]["rgb"] for i in sel],
                    depth=[views[i]["depth"] for i in sel],
                    mask=[~views[i]["sky"] for i in sel],
                    intrinsics=np.repeat(spec.K[None], len(sel), 0),
                    poses=spec.poses[idx[sel]],
                    timestamps=[float(spec.timestamps[idx[i]]) for i in sel],
                    metric=True,
                    extra={"trajectory": traj, "seed": scene_seed(seed, k)},
                )
                yield ch, sample_key("synthetic", scene, c)

    return write_job(
        out,
        name,
        chunks(),
        image_format=image_format,
        depth_format=depth_format,
        depth_scale=DEPTH_SCALE,
        max_samples=shard_samples or 1 << 30,
        info={"scenes": len(scene_ids), "seed": seed, "width": width, "height": height},
        fit=fit,
    )


def run_synthetic_shards(
    out: Path,
    scenes: int,
    seed: int,
    frames: int,
    width: int,
    height: int,
    chunk: int,
    scenes_per_shard: int,
    workers: int,
    image_format: str,
    shard_samples: int = 0,
    scene_types: Sequence[str] = SCENE_TYPES,
    fit: Sequence[Sequence[int]] | None = None,
    depth_format: str = "png16",
) -> dict:
    """One job per ``scenes_per_shard`` scenes: one shard, or a new shard every ``shard_samples`` chunks
    (a scene then spans shards; readers join it again). Finished jobs are skipped on a rerun."""
    import os

    types = tuple(scene_types)
    unknown = sorted(set(types) - set(SCENE_TYPES))
    if not types or unknown:
        raise InputError(f"scene_types must be a non-empty list of {list(SCENE_TYPES)}, got {list(types)}")
    out.mkdir(parents=True, exist_ok=True)
    groups = [list(range(s, min(s + scenes_per_shard, scenes))) for s in range(0, scenes, scenes_per_shard)]
    jobs = [
        (out, f"synthetic-{seed}-{g[0]:06d}", g, seed, frames, width, height, chunk, image_format,
         shard_samples, types, None if fit is None else [tuple(map(int, r)) for r in fit], depth_format)
        for g in groups
    ]  # fmt: skip
    workers = workers or min(os.cpu_count() or 1, len(jobs), 8)
    records = run_jobs(out, jobs, _job, workers=workers, desc="synthetic shards")
    from amb3r.data.shards import read_index

    index = read_index(out)
    failed = [r for r in records if "error" in r]
    return {
        "out": str(out),
        "shards": index["num_shards"],
        "samples": index["num_samples"],
        "frames": index["num_frames"],
        "scenes": index["num_scenes"],
        "scene_types": index["scene_types"],
        "skipped_jobs": sum(1 for r in records if r.get("skipped")),
        "failed_jobs": failed,
    }


def write_synthetic_shards(
    out: str | Path,
    scenes: int,
    seed: int = 0,
    frames: int = 48,
    width: int = 224,
    height: int = 168,
    chunk: int = 64,
    scenes_per_shard: int = 8,
    workers: int = 0,
    image_format: str = "jpg",
    shard_samples: int = 0,
    scene_types: Sequence[str] = SCENE_TYPES,
    fit: Sequence[Sequence[int]] | None = None,
    depth_format: str = "png16",
) -> dict:
    """Training shards (format 2) of ``scenes`` synthetic scenes cycling through ``scene_types`` (default
    the four types).

    Scene ``k`` has seed ``seed * 100003 + k`` and type ``scene_types[k % len(scene_types)]``; jobs of
    ``scenes_per_shard`` scenes write one shard family each, so an interrupted run resumes.
    ``shard_samples > 0`` starts a new shard every that many chunks (scenes then span shards).
    ``fit [(W, H), ...]``: frames stored at the largest size training at these buckets reads
    (:func:`amb3r.data.shards.fit_chunk`). ``depth_format``: ``png16`` or ``npy16`` (docs/data_format.md).
    """
    return run_synthetic_shards(
        Path(out), scenes, seed, frames, width, height, chunk, scenes_per_shard, workers, image_format,
        shard_samples, scene_types, fit, depth_format,
    )  # fmt: skip
