"""GTA-SfM (Wang & Shen, "Flow-Motion and Depth Network for Monocular Stereo and Beyond", 2020) -> shards.
``python -m data_prep.gta_sfm src=DIR out=DIR [split=train scenes= max_depth=500 pp_shift=0.5 pose=c2w
chunk=64 workers=0 image_format=jpg]``

Layout (as HKUST-Aerial-Robotics/Flow-Motion-Depth distributes it, ``extracted_dataset/``: the train and
test archives extracted into ``src``): ``src/{train,test}/<YYYYMMDD_HHMMSS>.hdf5``, one file per image
sequence, holding for every frame ``i`` the datasets ``image_i`` (the encoded image file as a uint8
array), ``depth_i`` (``(H, W)`` float depth in metres), ``K_i`` (``(3, 3)`` pinhole intrinsics) and
``pose_i`` (``(4, 4)`` camera-to-world, OpenCV axes, metres; the release does not say, public loaders
read it so; ``pose=w2c`` inverts it). ``src`` may also be one split folder or
one file. Reading needs h5py (the ``hypersim`` extra).

Conversion (one shard job per sequence; scene type ``outdoor``; metric; depth as 16-bit PNG in
centimetres, at most 655 m):
- K: the files put the principal point at ``(W/2, H/2)``, the image centre in pixel-edge coordinates;
  in this project's pixel-centre convention that is ``(W - 1)/2``, so ``pp_shift`` (0.5) is subtracted
  from ``cx`` and ``cy``.
- depth: non-finite, non-positive and farther than ``max_depth`` (the sky of the game's depth buffer)
  are masked to 0 and counted.
- split: the release's ``train`` / ``test`` folders (disjoint regions of the game map); ``split=`` picks one.
An unreadable file fails its sequence (reported in ``scenes_failed``, retried on a rerun); a frame with a
missing dataset, an undecodable image or mismatched sizes is reported and skipped.
"""

from __future__ import annotations

import json
import re
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from amb3r.errors import InputError

from .cli import parse_args, run_main
from .common import FrameRef, SceneJob, run_conversion, select_scenes

DEFAULTS = {
    "src": None,
    "out": None,
    "split": "train",
    "scenes": "",
    "max_depth": 500.0,
    "pp_shift": 0.5,
    "pose": "c2w",
    "chunk": 64,
    "workers": 0,
    "image_format": "jpg",
    "fit": None,  # paper or [[W, H], ...]: frames stored for these training buckets
    "depth_format": None,  # png16 | npy16 (faster to decode, ~2x larger); None: the converter\'s
}
SPLITS = ("train", "test")
DEPTH_SCALE = 100.0  # centimetres: up to 655 m
KEYS = ("image", "depth", "K", "pose")


def _h5py():
    try:
        import h5py
    except ImportError:
        raise InputError("the GTA-SfM converter reads HDF5: pip install 'amb3r[hypersim]' (h5py)") from None
    return h5py


def sequence_frames(path: Path, pp_shift: float, w2c: bool = False) -> list[FrameRef]:
    """One frame per ``image_i`` of sequence file ``path`` (K shifted to pixel centres, pose as stored)."""
    h5py = _h5py()
    try:
        fh = h5py.File(path, "r")
    except OSError as exc:
        raise InputError(f"{path}: unreadable HDF5 ({exc})") from None
    frames = []
    with fh:
        ids = sorted({int(m.group(1)) for k in fh.keys() if (m := re.fullmatch(r"image_(\d+)", k))})
        nan = np.full((4, 4), np.nan)
        for i in ids:
            fid = f"{i:05d}"
            missing = [f"{k}_{i}" for k in KEYS if f"{k}_{i}" not in fh]
            if missing:
                frames.append(
                    FrameRef(fid, path, path, np.eye(3), nan, problem=f"missing {', '.join(missing)}")
                )
                continue
            try:
                K = np.asarray(fh[f"K_{i}"][()], np.float64).reshape(3, 3).copy()
                pose = np.asarray(fh[f"pose_{i}"][()], np.float64).reshape(4, 4)
            except (ValueError, OSError) as exc:
                frames.append(FrameRef(fid, path, path, np.eye(3), nan, problem=f"bad K or pose ({exc})"))
                continue
            if w2c and np.isfinite(pose).all() and abs(np.linalg.det(pose[:3, :3])) > 1e-9:
                pose = np.linalg.inv(pose)
            K[0, 2] -= pp_shift
            K[1, 2] -= pp_shift
            frames.append(FrameRef(fid, path, path, K, pose, None, DEPTH_SCALE))
    return frames


def load_gta_frame(f: FrameRef, max_depth: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, None, int]:
    """RGB, depth (metres, invalid and beyond ``max_depth`` -> 0), K, no mask, pixels masked."""
    h5py = _h5py()
    i = int(f.frame_id)
    with h5py.File(f.rgb, "r") as fh:
        buf = np.asarray(fh[f"image_{i}"][()]).reshape(-1)
        depth = np.asarray(fh[f"depth_{i}"][()], np.float64)
    bgr = cv2.imdecode(buf.astype(np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"image_{i} does not decode")
    depth = np.squeeze(depth)
    if depth.shape != bgr.shape[:2]:
        raise InputError(f"depth_{i} {depth.shape} and image_{i} {bgr.shape[:2]} differ in size")
    bad = ~np.isfinite(depth) | (depth <= 0) | (depth > max_depth)
    depth = np.where(bad, 0.0, depth).astype(np.float32)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth, np.asarray(f.K, np.float64), None, int(bad.sum())


def find_sequences(src: Path, split: str) -> list[Path]:
    if src.is_file():
        return [src]
    base = src / split if (src / split).is_dir() else src
    return sorted(base.glob("*.hdf5")) + sorted(base.glob("*.h5"))


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    split = str(a["split"])
    if split not in SPLITS:
        raise InputError(f"split={split!r}: expected train or test")
    if not src.exists():
        raise InputError(f"src={src} does not exist")
    if src.is_dir() and any((src / s).is_dir() for s in SPLITS) and not (src / split).is_dir():
        raise InputError(f"{src} has no {split}/ folder")
    if a["pose"] not in ("c2w", "w2c"):
        raise InputError(f"pose={a['pose']!r}: expected c2w (camera-to-world, the default) or w2c")
    _h5py()
    seqs = find_sequences(src, split)
    by_name = {p.stem: p for p in seqs}
    seqs = [by_name[n] for n in select_scenes(list(by_name), a["scenes"])]
    if not seqs:
        raise InputError(f"{src}: no GTA-SfM sequence (<name>.hdf5) in {split}")
    jobs = [
        SceneJob(
            "gtasfm",
            p.stem,
            "outdoor",
            partial(sequence_frames, p, float(a["pp_shift"]), a["pose"] == "w2c"),
            out,
            int(a["chunk"]),
            str(a["image_format"]),
            store_depth_scale=DEPTH_SCALE,
            loader=partial(load_gta_frame, max_depth=float(a["max_depth"])),
        )
        for p in seqs
    ]
    summary = run_conversion(jobs, out, int(a["workers"]), desc="GTA-SfM sequences", fit=a["fit"],
                             depth_format=a["depth_format"])
    summary["split"] = split
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    run_main(main)
