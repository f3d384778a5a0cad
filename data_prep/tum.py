"""TUM RGB-D -> shards. ``python -m data_prep.tum src=DIR out=DIR [chunk=64 workers=0 image_format=jpg]``

``src`` is one sequence folder or a folder of them, each in the TUM layout: ``rgb.txt``, ``depth.txt``
(``timestamp path`` lines), ``groundtruth.txt`` (camera-to-world TUM), depth PNGs in metres × 5000.
RGB ↔ depth are associated by nearest timestamp (≤ 0.02 s), RGB ↔ ground truth by the nearest pose
(≤ 0.01 s, not interpolated, as evo associates). Intrinsics: ``calibration.txt`` (``fx fy cx cy``) when
present (synthetic sequences), else TUM's freiburg1/2/3 colour calibration chosen by the folder name.
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import numpy as np

from amb3r.errors import InputError
from amb3r.io.trajectory import read_tum

from .cli import parse_args, run_main
from .common import FrameRef, K_from, SceneJob, nearest, run_conversion

# TUM's published colour intrinsics (images are not undistorted)
FREIBURG = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3),
    "freiburg2": (520.9, 521.0, 325.1, 249.7),
    "freiburg3": (535.4, 539.2, 320.1, 247.6),
}
DEFAULTS = {
    "src": None,
    "out": None,
    "chunk": 64,
    "workers": 0,
    "image_format": "jpg",
    "fit": None,  # paper or [[W, H], ...]: frames stored for these training buckets
    "depth_format": None,  # png16 | npy16 (faster to decode, ~2x larger); None: the converter\'s
    "scene_type": "indoor",
}


def _list(path: Path) -> list[tuple[float, str]]:
    rows = []
    for ln in path.read_text().splitlines():
        if ln.strip() and not ln.startswith("#"):
            f = ln.split()
            rows.append((float(f[0]), f[1]))
    return rows


def intrinsics_for(seq: Path) -> np.ndarray:
    calib = seq / "calibration.txt"
    if calib.is_file():
        return K_from(*map(float, calib.read_text().split()[:4]))
    for key, vals in FREIBURG.items():
        if key in seq.name or key.replace("freiburg", "fr") in seq.name:
            return K_from(*vals)
    raise InputError(f"{seq}: no calibration.txt and the folder name names no freiburg1/2/3 camera")


def tum_frames(seq: Path) -> list[FrameRef]:
    rgb, depth = _list(seq / "rgb.txt"), _list(seq / "depth.txt")
    gt_t, gt_poses = read_tum(seq / "groundtruth.txt", invalid="nan")  # skipped per frame
    d_t = np.array([t for t, _ in depth])
    K = intrinsics_for(seq)
    frames = []
    for t, rel in rgb:
        j = nearest(d_t, t, 0.02)
        g = nearest(gt_t, t, 0.01)
        if j is None or g is None:
            continue  # no depth or no ground truth for this image
        frames.append(FrameRef(Path(rel).stem, seq / rel, seq / depth[j][1], K, gt_poses[g], t, 5000.0))
    return frames


def find_sequences(src: Path) -> list[Path]:
    if (src / "rgb.txt").is_file():
        return [src]
    seqs = sorted(p.parent for p in src.glob("*/rgb.txt"))
    if not seqs:
        raise InputError(f"{src}: no TUM sequence (a folder with rgb.txt, depth.txt, groundtruth.txt)")
    return seqs


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    jobs = [
        SceneJob(
            "tum",
            s.name,
            a["scene_type"],
            partial(tum_frames, s),
            out,
            int(a["chunk"]),
            str(a["image_format"]),
            store_depth_scale=5000.0,
        )
        for s in find_sequences(src)
    ]
    summary = run_conversion(jobs, out, int(a["workers"]), desc="TUM sequences", fit=a["fit"],
                             depth_format=a["depth_format"])
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    run_main(main)
