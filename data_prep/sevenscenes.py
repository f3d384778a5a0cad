"""Microsoft 7-Scenes -> shards. ``python -m data_prep.sevenscenes src=DIR out=DIR [chunk=64 workers=0]``

Layout: ``src/<scene>/seq-XX/frame-XXXXXX.color.png``, ``.depth.png`` (16-bit millimetres, 65535 =
invalid), ``.pose.txt`` (4x4 camera-to-world). Kinect v1, 640x480, fx = fy = 585, cx = 320, cy = 240
(the depth is not registered to the colour image; the usual approximation is kept).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from amb3r.errors import InputError
from amb3r.io.images import natural_key

from .cli import parse_args, run_main
from .common import FrameRef, K_from, convert_indoor_scenes, read_matrix

DEFAULTS = {
    "src": None, "out": None, "chunk": 64, "workers": 0, "image_format": "jpg",
    "fit": None, "depth_format": None,
}
K7 = (585.0, 585.0, 320.0, 240.0)


def seq_frames(seq: Path) -> list[FrameRef]:
    frames = []
    for c in sorted(seq.glob("frame-*.color.png"), key=lambda p: natural_key(p.name)):
        stem = c.name[: -len(".color.png")]
        pose_file = seq / f"{stem}.pose.txt"
        try:
            pose = read_matrix(pose_file)
        except (OSError, ValueError):
            pose = None
        frames.append(
            FrameRef(
                stem,
                c,
                seq / f"{stem}.depth.png",
                K_from(*K7),
                pose if pose is not None else np.full((4, 4), np.nan),
                None,
                1000.0,
                invalid_value=65535,
            )
        )
    return frames


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    seqs = sorted(p for p in src.glob("*/seq-*") if p.is_dir()) or sorted(
        p for p in src.glob("seq-*") if p.is_dir()
    )
    if not seqs:
        raise InputError(f"{src}: no 7-Scenes sequences (<scene>/seq-XX/frame-XXXXXX.color.png)")
    scenes = [(f"{s.parent.name}_{s.name}", partial(seq_frames, s)) for s in seqs]
    return convert_indoor_scenes("7scenes", scenes, out, a, desc="7-Scenes sequences")


if __name__ == "__main__":
    run_main(main)
