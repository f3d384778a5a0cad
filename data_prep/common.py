"""What every converter shares: per-frame validation, chunking, parallel jobs over scenes, the summary."""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from amb3r.data.shards import Chunk, run_jobs, sample_key, write_job
from amb3r.errors import DataError, InputError
from amb3r.geometry.rotations import quaternion_to_matrix
from amb3r.io.depth import read_depth
from amb3r.io.images import read_image
from amb3r.utils.files import atomic_write_text

log = logging.getLogger(__name__)


@dataclass
class FrameRef:
    """One raw frame: files, intrinsics of the RGB image ``K (3, 3)``, camera-to-world ``pose (4, 4)``.

    ``depth_scale``: PNG depth value per metre (e.g. 1000 for millimetres); ignored for ``.npy``.
    ``invalid_value``: raw PNG value meaning "no depth" (e.g. 65535 in 7-Scenes), besides 0.
    ``extra_files``: other files the frame needs (e.g. its pose file); a missing one skips the frame.
    ``problem``: set when the frame is known to be unusable before it is read (e.g. its record lies past
    a corrupt point of a container file): the frame is reported with this reason and skipped.
    """

    frame_id: str
    rgb: Path
    depth: Path
    K: np.ndarray
    pose: np.ndarray
    timestamp: float | None = None
    depth_scale: float = 1000.0
    invalid_value: int | None = None
    mask: Path | None = None
    extra_files: tuple[Path, ...] = ()
    problem: str | None = None


@dataclass
class SceneJob:
    dataset: str
    scene: str
    scene_type: str
    frames: Callable[[], list[FrameRef]]  # built inside the worker (may read large pose files)
    out: Path
    chunk: int = 64
    image_format: str = "jpg"
    depth_format: str = "png16"
    store_depth_scale: float = 1000.0
    metric: bool = True
    # training buckets [(W, H), ...] to store the frames for (amb3r.data.shards.fit_chunk); None: as read
    fit: tuple | None = None
    # reads one frame's files -> (rgb, depth, K, mask, masked pixel count); None: :func:`load_frame`
    loader: Callable[[FrameRef], tuple] | None = None

    def __str__(self) -> str:  # short, for logs and the summary's scenes_failed
        return f"{self.dataset}/{self.scene}"


def check_pose(pose: np.ndarray, tol: float = 1e-3) -> str | None:
    """None if ``pose (4, 4)`` is a finite rigid transform, else the reason."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        return "non-finite pose"
    R = pose[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > tol or np.linalg.det(R) < 0:
        return "rotation not orthonormal"
    return None


def load_frame(f: FrameRef) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, int]:
    """Read and validate one frame: returns rgb, depth (metres, invalid -> 0), K for that size, mask, and the
    number of depth pixels masked out (NaN / inf / negative / the invalid value)."""
    rgb = read_image(f.rgb)
    if f.depth.suffix.lower() == ".png" and f.invalid_value is not None:
        raw = cv2.imread(str(f.depth), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise InputError(f"{f.depth}: unreadable depth image")
        depth = np.where(raw == f.invalid_value, 0, raw).astype(np.float32) / np.float32(f.depth_scale)
    else:
        depth = read_depth(f.depth, f.depth_scale)
    bad = ~np.isfinite(depth) | (depth < 0)
    depth = np.where(bad, 0, depth).astype(np.float32)
    K = np.asarray(f.K, dtype=np.float64).copy()
    if rgb.shape[:2] != depth.shape:
        # the reference brings RGB to the depth map's resolution; K follows (half-pixel-centre scaling)
        h, w = depth.shape
        sx, sy = w / rgb.shape[1], h / rgb.shape[0]
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 2] = sx * (K[0, 2] + 0.5) - 0.5
        K[1, 2] = sy * (K[1, 2] + 0.5) - 0.5
    mask = None
    if f.mask is not None:
        mask = read_image(f.mask)[..., 0] > 127
    return rgb, depth, K, mask, int(bad.sum())


def convert_scene(job: SceneJob) -> dict:
    """Validate the frames of one scene and write them as chunks of up to ``job.chunk`` frames."""
    stats = {"frames_written": 0, "frames_skipped": 0, "depth_pixels_masked": 0, "problems": [],
             "skip_reasons": {}}

    def note(msg: str, reason: str = "other") -> None:
        stats["frames_skipped"] += 1
        stats["skip_reasons"][reason] = stats["skip_reasons"].get(reason, 0) + 1
        if len(stats["problems"]) < 20:
            stats["problems"].append(msg)
        log.warning("%s/%s: %s", job.dataset, job.scene, msg)

    def chunks():
        frames = job.frames()
        if not frames:
            note("no frame with files and a pose was found", "no_frames")
            stats["frames_skipped"] -= 1
        buf: list = []
        k = 0
        for f in frames:
            if f.problem:
                note(f"frame {f.frame_id}: {f.problem}; skipped")
                continue
            missing = [str(p) for p in (f.rgb, f.depth, *f.extra_files) if not Path(p).is_file()]
            if missing:
                note(f"frame {f.frame_id}: missing {', '.join(missing)}; skipped", "missing_file")
                continue
            why = check_pose(f.pose)
            if why:
                note(f"frame {f.frame_id}: {why}; skipped", "bad_pose")
                continue
            try:
                rgb, depth, K, mask, n_bad = (job.loader or load_frame)(f)
            except Exception as exc:  # noqa: BLE001 - a broken file skips the frame, not the scene
                note(f"frame {f.frame_id}: {exc}; skipped", "unreadable_frame")
                continue
            stats["depth_pixels_masked"] += n_bad
            buf.append((f, rgb, depth, K, mask))
            if len(buf) == job.chunk:
                yield _chunk(job, buf), sample_key(job.dataset, job.scene, k)
                stats["frames_written"] += len(buf)
                k, buf = k + 1, []
        if buf:
            yield _chunk(job, buf), sample_key(job.dataset, job.scene, k)
            stats["frames_written"] += len(buf)

    name = f"{_slug(job.dataset)}-{_slug(job.scene)}"
    rec = write_job(
        job.out,
        name,
        chunks(),
        image_format=job.image_format,
        depth_format=job.depth_format,
        depth_scale=job.store_depth_scale,
        info={"dataset": job.dataset, "scene": job.scene},
        fit=job.fit,
    )
    if rec.get("skipped"):
        return rec
    rec.update(stats)
    # the done-marker records the validation counts too
    atomic_write_text(Path(job.out) / f"{name}.done.json", json.dumps(rec, indent=1) + "\n")
    return rec


def _chunk(job: SceneJob, buf: list) -> Chunk:
    has_mask = any(b[4] is not None for b in buf)
    return Chunk(
        job.dataset,
        job.scene,
        job.scene_type,
        [b[0].frame_id for b in buf],
        [b[1] for b in buf],
        [b[2] for b in buf],
        np.stack([b[3] for b in buf]),
        np.stack([b[0].pose for b in buf]),
        [b[4] if b[4] is not None else np.ones(b[2].shape, bool) for b in buf] if has_mask else None,
        [b[0].timestamp for b in buf] if all(b[0].timestamp is not None for b in buf) else None,
        job.metric,
    )


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in str(s))


def run_conversion(
    jobs: list[SceneJob],
    out: str | Path,
    workers: int = 0,
    desc: str = "scenes",
    fit: Any = None,
    depth_format: str | None = None,
) -> dict:
    """Convert every scene (in parallel), build ``index.json`` and print/return a summary. ``fit`` and
    ``depth_format``: the converters' ``fit=`` (:func:`fit_resolutions`) and ``depth_format=`` options
    (None: the converter's own, 16-bit PNG unless it says otherwise), applied to every job."""
    out = Path(out)
    from amb3r.cli.settings import validate

    validate("data_prep.convert", {"chunk": jobs[0].chunk if jobs else 1, "workers": int(workers),
                                   "image_format": jobs[0].image_format if jobs else "jpg", "fit": fit,
                                   "depth_format": depth_format})  # fmt: skip
    if not jobs:
        raise InputError(f"no scenes found to convert (nothing written to {out})")
    for job in jobs:
        job.fit = fit_resolutions(fit)
        if depth_format is not None:
            job.depth_format = str(depth_format)
    out.mkdir(parents=True, exist_ok=True)
    workers = workers or min(os.cpu_count() or 1, len(jobs), 8)
    records = run_jobs(out, jobs, convert_scene, workers=workers, desc=desc)
    summary = {
        "out": str(out),
        "scenes": len(jobs),
        "scenes_failed": [r for r in records if "error" in r],
        "scenes_resumed": sum(1 for r in records if r.get("skipped")),
        "frames_written": sum(r.get("frames_written", 0) for r in records),
        "frames_skipped": sum(r.get("frames_skipped", 0) for r in records),
        "depth_pixels_masked": sum(r.get("depth_pixels_masked", 0) for r in records),
        "samples": sum(s["samples"] for r in records for s in r.get("shards", [])),
        "skip_reasons": _sum_reasons(records),
        "problems": [p for r in records for p in r.get("problems", [])][:20],
    }
    done = [r for r in records if "error" not in r]
    if not done or (not summary["scenes_resumed"] and summary["frames_written"] == 0):
        first = summary["scenes_failed"][0]["error"] if summary["scenes_failed"] else (
            summary["problems"][0] if summary["problems"] else "no frame was usable")
        raise DataError(
            f"nothing converted: {len(summary['scenes_failed'])} of {len(jobs)} scene(s) failed and "
            f"{summary['frames_written']} frames were written to {out} (skipped by reason: "
            f"{summary['skip_reasons']}); first problem: {first}"
        )
    return summary


def _sum_reasons(records: list[dict]) -> dict[str, int]:
    total: dict[str, int] = {}
    for r in records:
        for k, v in (r.get("skip_reasons") or {}).items():
            total[k] = total.get(k, 0) + int(v)
    return total


def convert_indoor_scenes(
    dataset: str,
    scenes: list[tuple[str, Callable[[], list[FrameRef]]]],
    out: Path,
    args: dict,
    desc: str,
    scene_type: str = "indoor",
) -> dict:
    """One :class:`SceneJob` per ``(name, frames)`` with the common ``chunk``/``image_format``/``workers``
    arguments, converted by :func:`run_conversion`; prints the JSON summary and returns it."""
    from amb3r.cli.settings import validate

    validate("data_prep.convert", args)
    jobs = [
        SceneJob(dataset, name, scene_type, frames, out, int(args["chunk"]), str(args["image_format"]))
        for name, frames in scenes
    ]
    summary = run_conversion(jobs, out, int(args["workers"]), desc=desc, fit=args.get("fit"),
                             depth_format=args.get("depth_format"))  # fmt: skip
    print(json.dumps(summary))
    return summary


def fit_resolutions(value: Any) -> tuple | None:
    """The converters' ``fit=`` option: None (frames stored as read), ``paper`` (the reference's six
    518-wide buckets, :data:`amb3r.data.PAPER_RESOLUTIONS`) or a list of ``[W, H]`` training buckets."""
    if value is None or (isinstance(value, str) and value.lower() == "none"):
        return None
    if isinstance(value, str) and value == "paper":
        from amb3r.data.views import PAPER_RESOLUTIONS

        return tuple(PAPER_RESOLUTIONS)
    return tuple((int(w), int(h)) for w, h in value)


def K_from(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)


def read_matrix(path: Path) -> np.ndarray:
    """A whitespace-separated matrix file (e.g. a 4x4 pose)."""
    return np.loadtxt(path, dtype=np.float64)


def nearest(stamps: np.ndarray, t: float, max_dt: float) -> int | None:
    """Index of the stamp nearest to ``t`` within ``max_dt`` seconds, else None."""
    if len(stamps) == 0:
        return None
    i = int(np.argmin(np.abs(stamps - t)))
    return i if abs(stamps[i] - t) <= max_dt else None


def read_exr(path: Path, channels: tuple[str, ...] = ("Z", "Y", "R", "V", "depth")) -> np.ndarray:
    """One channel of an OpenEXR file as float32 ``(H, W)``: the first of ``channels`` the file has, else
    its only (or first) channel. Reads with the ``OpenEXR`` package (the ``exr`` extra), which handles
    every EXR compression; OpenCV's reader is off by default and absent from some wheels."""
    try:
        import OpenEXR
    except ImportError:
        raise InputError(f"{path}: reading EXR needs the OpenEXR package: pip install 'amb3r[exr]'") from None
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            found = {k: v.pixels for k, v in f.channels().items()}
    except Exception as exc:  # noqa: BLE001 - the binding raises plain RuntimeError/OSError on bad files
        raise InputError(f"{path}: unreadable EXR ({exc})") from None
    if not found:
        raise InputError(f"{path}: EXR without channels")
    name = next((c for c in channels if c in found), sorted(found)[0])
    arr = np.asarray(found[name], dtype=np.float32)
    if arr.ndim != 2:
        raise InputError(f"{path}: EXR channel {name} has shape {arr.shape}, expected (H, W)")
    return arr


def ray_norms(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """``|K^-1 (u, v, 1)|`` per pixel ``(H, W)``: the distance along a pixel's ray per unit of planar
    depth, so ``z = ray_distance / ray_norms(K, W, H)``."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return np.sqrt(x * x + y * y + 1.0)


def select_scenes(names: list[str], spec: object) -> list[str]:
    """The names listed in ``scenes=`` (comma-separated or a list; empty keeps all). Names of digits (and
    underscores) also match by number: the command line reads ``scenes=0003`` as 3 and
    ``scenes=20190124_203632`` as 20190124203632. A listed name that is not there is refused, so a typo
    does not silently convert nothing."""
    if spec in (None, "", []):
        return names
    tokens = spec if isinstance(spec, (list, tuple)) else str(spec).split(",")
    want = [str(t).strip() for t in tokens if str(t).strip()]

    def number(text: str) -> int | None:
        digits = text.replace("_", "")
        return int(digits) if digits.isdigit() and not text.startswith("_") else None

    def match(name: str, tok: str) -> bool:
        return name == tok or (number(name) is not None and number(name) == number(tok))

    missing = [t for t in want if not any(match(n, t) for n in names)]
    if missing:
        raise InputError(f"scenes={','.join(missing)}: not found (have e.g. {', '.join(names[:5])})")
    return [n for n in names if any(match(n, t) for t in want)]


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` (scalar first, as ASE and Map-free store it) -> rotation
    ``(3, 3)``; NaN when ``q`` is (near) zero."""
    q = np.asarray(q, np.float64)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-8:
        return np.full((3, 3), np.nan)
    return quaternion_to_matrix(q[[1, 2, 3, 0]] / n)
