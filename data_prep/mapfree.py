"""Map-free Relocalization (Niantic, ECCV 2022) -> shards.
``python -m data_prep.mapfree src=DIR out=DIR [split=train depth=mvs mask= metric=auto scenes= stride=1
chunk=64 workers=0 image_format=jpg]``

Layout (the release's ``train.zip`` / ``val.zip`` extracted into ``src``, as research.nianticlabs.com/
mapfree-reloc-benchmark/dataset distributes them): ``src/{train,val,test}/sNNNNN/`` with
``intrinsics.txt`` (``seqK/frame_NNNNN.jpg fx fy cx cy width height`` per frame), ``poses.txt``
(``seqK/frame_NNNNN.jpg qw qx qy qz tx ty tz``, world-to-camera: ``x_cam = R(q) x_world + t``, metres) and
``seq0/``, ``seq1/`` of ``frame_NNNNN.jpg``. ``src`` may also be one split folder or one scene.

The release has no depth. Depth is read per frame as ``seqK/frame_NNNNN.<depth>.png`` (16-bit
millimetres, 0 = none), the naming the benchmark uses for depth maps that sit beside the images:
``depth=mvs`` for multi-view-stereo depth computed from the released poses (e.g. COLMAP MVS, as
feed-forward reconstruction projects publish for the training scenes), ``depth=dptkitti`` or ``dptnyu``
for Niantic's DPT estimates (val/test only). An optional ``mask=<name>`` reads
``frame_NNNNN.<name>.png`` (255 = valid). ``metric=auto`` marks MVS depth metric (it is triangulated with
the metric poses) and DPT depth not (a network's scale).

One shard job per scene (both scans share the world frame: in val, the query scan is given relative to
the reference frame ``seq0/frame_00000``); scene type ``outdoor``. The test split's poses are withheld
(all-zero lines), so ``split=test`` is refused; a zero or non-finite pose line is reported and its frame
skipped.
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import numpy as np

from amb3r.errors import InputError

from .cli import parse_args, run_main
from .common import FrameRef, K_from, SceneJob, quat_wxyz_to_matrix, run_conversion, select_scenes

DEFAULTS = {
    "src": None,
    "out": None,
    "split": "train",
    "depth": "mvs",
    "mask": "",
    "metric": "auto",
    "scenes": "",
    "stride": 1,
    "chunk": 64,
    "workers": 0,
    "image_format": "jpg",
    "fit": None,  # paper or [[W, H], ...]: frames stored for these training buckets
    "depth_format": None,  # png16 | npy16 (faster to decode, ~2x larger); None: the converter\'s
}
SPLITS = ("train", "val", "test")
ESTIMATED_DEPTH = ("dptkitti", "dptnyu")


def _table(path: Path, ncols: int) -> dict[str, list[float]]:
    rows = {}
    for ln in path.read_text().splitlines():
        f = ln.split()
        if not f or f[0].startswith("#"):
            continue
        try:
            rows[f[0]] = [float(x) for x in f[1 : 1 + ncols]]
        except ValueError:
            rows[f[0]] = [np.nan] * ncols
    return rows


def scene_frames(scene: Path, depth: str, mask: str, stride: int) -> list[FrameRef]:
    """Frames of both scans of ``scene`` with K and OpenCV camera-to-world poses (metres)."""
    intr = _table(scene / "intrinsics.txt", 6)
    poses = _table(scene / "poses.txt", 7)
    frames = []
    for name in sorted(intr)[::stride]:
        k = intr[name]
        p = poses.get(name)
        c2w = np.full((4, 4), np.nan)
        if p is not None and len(p) == 7:
            w2c = np.eye(4)
            w2c[:3, :3] = quat_wxyz_to_matrix(p[:4])
            w2c[:3, 3] = p[4:]
            if np.isfinite(w2c).all():
                c2w = np.linalg.inv(w2c)
        img = scene / name
        stem = img.with_suffix("")
        frames.append(
            FrameRef(
                name.replace("/", "_").removesuffix(".jpg"),
                img,
                stem.with_name(f"{stem.name}.{depth}.png"),
                K_from(*k[:4]),
                c2w,
                None,
                1000.0,
                mask=stem.with_name(f"{stem.name}.{mask}.png") if mask else None,
            )
        )
    return frames


def find_scenes(src: Path, split: str) -> list[Path]:
    if (src / "poses.txt").is_file():
        return [src]
    base = src / split if (src / split).is_dir() else src
    return sorted(
        p for p in base.glob("s[0-9]*") if (p / "poses.txt").is_file() and (p / "intrinsics.txt").is_file()
    )


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    split = str(a["split"])
    if split not in SPLITS:
        raise InputError(f"split={split!r}: expected train or val")
    if split == "test":
        raise InputError(
            "split=test: the Map-free test poses are withheld by the benchmark; use train or val"
        )
    if not src.is_dir():
        raise InputError(f"src={src} is not a folder")
    if any((src / s).is_dir() for s in SPLITS) and not (src / split).is_dir():
        raise InputError(f"{src} has no {split}/ folder")
    depth, mask = str(a["depth"]).strip(), str(a["mask"] or "").strip()
    if not depth or "/" in depth or "." in depth:
        raise InputError(f"depth={depth!r}: the name in seqK/frame_NNNNN.<depth>.png (e.g. mvs, dptkitti)")
    metric = str(a["metric"]).lower()
    if metric not in ("auto", "true", "false"):
        raise InputError(f"metric={a['metric']!r}: expected auto, true or false")
    is_metric = depth not in ESTIMATED_DEPTH if metric == "auto" else metric == "true"
    scenes = find_scenes(src, split)
    by_name = {s.name: s for s in scenes}
    scenes = [by_name[n] for n in select_scenes(list(by_name), a["scenes"])]
    if not scenes:
        raise InputError(f"{src}: no Map-free scene (sNNNNN/ with poses.txt and intrinsics.txt) in {split}")
    jobs = [
        SceneJob(
            "mapfree",
            s.name,
            "outdoor",
            partial(scene_frames, s, depth, mask, int(a["stride"])),
            out,
            int(a["chunk"]),
            str(a["image_format"]),
            store_depth_scale=1000.0,
            metric=is_metric,
        )
        for s in scenes
    ]
    summary = run_conversion(jobs, out, int(a["workers"]), desc="Map-free scenes", fit=a["fit"],
                             depth_format=a["depth_format"])
    summary["split"] = split
    summary["depth"] = {"source": depth, "metric": is_metric}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    run_main(main)
