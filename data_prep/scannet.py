"""ScanNet (exported with the SensReader) -> shards. ``python -m data_prep.scannet src=DIR out=DIR``

Layout: ``src/sceneXXXX_XX/{color/N.jpg, depth/N.png (16-bit mm), pose/N.txt (4x4 camera-to-world),
intrinsic/intrinsic_color.txt (4x4)}``. Frames with an invalid pose (ScanNet marks them with -inf) are
reported and skipped. RGB is brought to the depth resolution (640x480) with K scaled to match.
Options: ``chunk=64 workers=0 image_format=jpg stride=1`` (``stride``: keep every n-th frame).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from amb3r.errors import InputError
from amb3r.io.images import natural_key

from .cli import parse_args, run_main
from .common import FrameRef, convert_indoor_scenes, read_matrix

DEFAULTS = {
    "src": None, "out": None, "chunk": 64, "workers": 0, "image_format": "jpg",
    "fit": None, "depth_format": None, "stride": 1,
}


def scene_frames(scene: Path, stride: int) -> list[FrameRef]:
    K = read_matrix(scene / "intrinsic" / "intrinsic_color.txt")[:3, :3]
    frames = []
    colors = sorted((scene / "color").glob("*.jpg"), key=lambda p: natural_key(p.name))[::stride]
    for c in colors:
        try:
            pose = read_matrix(scene / "pose" / f"{c.stem}.txt")
        except (OSError, ValueError):
            pose = np.full((4, 4), np.nan)
        frames.append(FrameRef(c.stem, c, scene / "depth" / f"{c.stem}.png", K, pose, None, 1000.0))
    return frames


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    scenes = (
        [src] if (src / "color").is_dir() else sorted(p for p in src.glob("scene*") if (p / "color").is_dir())
    )
    if not scenes:
        raise InputError(f"{src}: no exported ScanNet scene (sceneXXXX_XX/color, depth, pose, intrinsic)")
    scenes = [(s.name, partial(scene_frames, s, int(a["stride"]))) for s in scenes]
    return convert_indoor_scenes("scannet", scenes, out, a, desc="ScanNet scenes")


if __name__ == "__main__":
    run_main(main)
