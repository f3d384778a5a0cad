"""Virtual KITTI 2 -> shards. ``python -m data_prep.vkitti2 src=DIR out=DIR [cameras=0,1 chunk=64 workers=0]``

Layout (as distributed): ``src/SceneXX/<variation>/frames/rgb/Camera_K/rgb_NNNNN.jpg``,
``frames/depth/Camera_K/depth_NNNNN.png`` (16-bit centimetres; 65535 = sky / beyond 655 m, masked),
``intrinsic.txt`` (``frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]``) and ``extrinsic.txt`` (``frame
cameraID`` then the row-major 4x4 world-to-camera matrix), each with a header line. One scene per
(SceneXX, variation, camera); scene type ``driving``.
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import numpy as np

from amb3r.errors import InputError

from .cli import parse_args, run_main
from .common import FrameRef, K_from, SceneJob, run_conversion

DEFAULTS = {
    "src": None, "out": None, "cameras": "0", "chunk": 64, "workers": 0, "image_format": "jpg",
    "fit": None, "depth_format": None,
}


def _table(path: Path) -> dict[tuple[int, int], list[float]]:
    rows = {}
    for ln in path.read_text().splitlines()[1:]:
        f = ln.split()
        if len(f) >= 3:
            rows[(int(f[0]), int(f[1]))] = [float(x) for x in f[2:]]
    return rows


def vkitti_frames(var: Path, cam: int) -> list[FrameRef]:
    intr, extr = _table(var / "intrinsic.txt"), _table(var / "extrinsic.txt")
    frames = []
    for (f, c), k in sorted(intr.items()):
        if c != cam:
            continue
        E = np.array(extr.get((f, c), [np.nan] * 16), dtype=np.float64).reshape(4, 4)
        pose = (
            np.linalg.inv(E) if np.isfinite(E).all() else np.full((4, 4), np.nan)
        )  # world-to-camera in file
        frames.append(
            FrameRef(
                f"{f:05d}",
                var / "frames" / "rgb" / f"Camera_{cam}" / f"rgb_{f:05d}.jpg",
                var / "frames" / "depth" / f"Camera_{cam}" / f"depth_{f:05d}.png",
                K_from(*k[:4]),
                pose,
                f * 0.1,
                100.0,
                invalid_value=65535,
            )
        )
    return frames


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    cams = [int(c) for c in str(a["cameras"]).split(",") if str(c).strip()]
    variations = sorted(p.parent for p in src.glob("*/*/intrinsic.txt"))
    if not variations:
        raise InputError(f"{src}: no Virtual KITTI 2 scene (SceneXX/<variation>/intrinsic.txt)")
    jobs = [
        SceneJob(
            "vkitti2",
            f"{v.parent.name}_{v.name}_cam{c}",
            "driving",
            partial(vkitti_frames, v, c),
            out,
            int(a["chunk"]),
            str(a["image_format"]),
            store_depth_scale=100.0,
        )
        for v in variations
        for c in cams
    ]
    summary = run_conversion(jobs, out, int(a["workers"]), desc="VKITTI2 sequences", fit=a["fit"],
                             depth_format=a["depth_format"])
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    run_main(main)
