"""A generic folder -> shards. ``python -m data_prep.generic src=DIR out=DIR [options]``

``src`` is one scene folder or a folder of scene folders, each holding::

    images/          RGB images (any common format; natural sort order)
    depth/           depth maps with the same stems: 16-bit PNG (value / depth_scale = metres) or .npy
    poses: either a TUM file (default ``groundtruth.txt``; line i = image i when the counts match, else
           matched by timestamp = image stem within 0.02 s) or a COLMAP model in ``sparse/`` or
           ``sparse/0/`` (image names relative to ``images/``; intrinsics from its cameras)
    calibration.txt  ``fx fy cx cy`` (needed with TUM poses)

Options: ``images=images depth=depth poses=groundtruth.txt depth_scale=1000 scene_type=indoor metric=true
chunk=64 workers=0 image_format=jpg dataset=generic``.
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

from amb3r.errors import InputError
from amb3r.io.colmap import read_model
from amb3r.io.images import list_images
from amb3r.io.trajectory import read_tum

from .cli import parse_args, run_main
from .common import FrameRef, K_from, SceneJob, nearest, run_conversion

DEFAULTS = {
    "src": None,
    "out": None,
    "images": "images",
    "depth": "depth",
    "poses": "groundtruth.txt",
    "depth_scale": 1000.0,
    "scene_type": "indoor",
    "metric": True,
    "chunk": 64,
    "workers": 0,
    "image_format": "jpg",
    "fit": None,  # paper or [[W, H], ...]: frames stored for these training buckets
    "depth_format": None,  # png16 | npy16 (faster to decode, ~2x larger); None: the converter\'s
    "dataset": "generic",
}


def _depth_for(depth_dir: Path, stem: str) -> Path:
    for ext in (".png", ".npy", ".PNG"):
        if (depth_dir / (stem + ext)).exists():
            return depth_dir / (stem + ext)
    return depth_dir / (stem + ".png")  # reported missing by the converter


def generic_frames(scene: Path, images: str, depth: str, poses: str, depth_scale: float) -> list[FrameRef]:
    imgs = list_images(scene / images)
    ddir = scene / depth
    sparse = next(
        (
            p
            for p in (scene / "sparse" / "0", scene / "sparse")
            if (p / "cameras.txt").is_file() or (p / "cameras.bin").is_file()
        ),
        None,
    )
    frames = []
    if (scene / poses).is_file():
        calib = scene / "calibration.txt"
        if not calib.is_file():
            raise InputError(f"{scene}: TUM poses need calibration.txt (fx fy cx cy)")
        K = K_from(*map(float, calib.read_text().split()[:4]))
        ts, P = read_tum(scene / poses, invalid="nan")  # skipped per frame
        by_order = len(ts) == len(imgs)
        for i, img in enumerate(imgs):
            if by_order:
                j = i
            else:
                try:
                    j = nearest(ts, float(img.stem), 0.02)
                except ValueError:
                    j = None
            if j is None:
                continue
            frames.append(
                FrameRef(img.stem, img, _depth_for(ddir, img.stem), K, P[j], float(ts[j]), depth_scale)
            )
    elif sparse is not None:
        model = read_model(sparse)
        by_name = {im.name: im for im in model.images.values()}
        for img in imgs:
            im = by_name.get(img.name)
            if im is None:
                continue
            frames.append(
                FrameRef(
                    img.stem,
                    img,
                    _depth_for(ddir, img.stem),
                    model.cameras[im.camera_id].K(),
                    im.pose(),
                    None,
                    depth_scale,
                )
            )
    else:
        raise InputError(f"{scene}: no poses (neither {poses} nor a COLMAP model in sparse/)")
    return frames


def find_scenes(src: Path, images: str) -> list[Path]:
    if (src / images).is_dir():
        return [src]
    scenes = sorted(p.parent for p in src.glob(f"*/{images}") if p.is_dir())
    if not scenes:
        raise InputError(f"{src}: no scene folder with an {images}/ sub-folder")
    return scenes


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    jobs = [
        SceneJob(
            str(a["dataset"]),
            s.name,
            str(a["scene_type"]),
            partial(generic_frames, s, a["images"], a["depth"], a["poses"], float(a["depth_scale"])),
            out,
            int(a["chunk"]),
            str(a["image_format"]),
            metric=bool(a["metric"]),
        )
        for s in find_scenes(src, a["images"])
    ]
    summary = run_conversion(jobs, out, int(a["workers"]), desc="scenes", fit=a["fit"],
                             depth_format=a["depth_format"])
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    run_main(main)
