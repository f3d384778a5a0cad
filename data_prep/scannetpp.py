"""ScanNet++ (iPhone stream, after the toolkit's extraction) -> shards.
``python -m data_prep.scannetpp src=DIR out=DIR [stride=1 chunk=64 workers=0]``

Layout: ``src/<scene_id>/iphone/rgb/frame_NNNNNN.jpg``, ``iphone/depth/frame_NNNNNN.png`` (16-bit
millimetres, lower resolution than RGB: RGB is brought to the depth resolution with K scaled) and
``iphone/pose_intrinsic_imu.json`` mapping ``frame_NNNNNN`` to ``{"aligned_pose": 4x4 camera-to-world,
"intrinsic": 3x3, ...}``. ``src`` may also be the ``data/`` folder of the release.
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import numpy as np

from amb3r.errors import InputError

from .cli import parse_args, run_main
from .common import FrameRef, convert_indoor_scenes

DEFAULTS = {
    "src": None, "out": None, "stride": 1, "chunk": 64, "workers": 0, "image_format": "jpg",
    "fit": None, "depth_format": None,
}


def scene_frames(scene: Path, stride: int) -> list[FrameRef]:
    ip = scene / "iphone"
    meta = json.loads((ip / "pose_intrinsic_imu.json").read_text())
    frames = []
    for name in sorted(meta)[::stride]:
        m = meta[name]
        pose = np.asarray(m.get("aligned_pose", m.get("pose", np.full((4, 4), np.nan))), dtype=np.float64)
        K = np.asarray(m["intrinsic"], dtype=np.float64).reshape(3, 3)
        frames.append(
            FrameRef(name, ip / "rgb" / f"{name}.jpg", ip / "depth" / f"{name}.png", K, pose, None, 1000.0)
        )
    return frames


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    scenes = sorted(p.parent.parent for p in src.glob("*/iphone/pose_intrinsic_imu.json"))
    if (src / "iphone" / "pose_intrinsic_imu.json").is_file():
        scenes = [src]
    if not scenes:
        raise InputError(f"{src}: no ScanNet++ scene (<scene>/iphone/pose_intrinsic_imu.json)")
    scenes = [(s.name, partial(scene_frames, s, int(a["stride"]))) for s in scenes]
    return convert_indoor_scenes("scannetpp", scenes, out, a, desc="ScanNet++ scenes")


if __name__ == "__main__":
    run_main(main)
