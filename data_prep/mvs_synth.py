"""MVS-Synth (DeepMVS, Huang et al. CVPR 2018) -> shards.
``python -m data_prep.mvs_synth src=DIR out=DIR [variant=GTAV_720 scenes= units_per_metre=10 stride=1
chunk=64 workers=0 image_format=jpg]``

Layout (as downloaded from the DeepMVS project page, one archive per resolution): ``src`` is a
``GTAV_<res>`` folder, or the folder holding them (``variant=`` picks one). Sequences ``NNNN/`` hold
``images/NNNN.png``, ``depths/NNNN.exr`` (one float channel, planar depth, ``inf`` = sky) and
``poses/NNNN.json`` (``extrinsic``: 4x4 world-to-camera; ``f_x, f_y, c_x, c_y``: pixels of that
resolution). See docs/data_format.md, "MVS-Synth", for the conventions and why.

- Pose: the extrinsic's rotation is a reflection (GTA V's world is left-handed); the camera frame is
  OpenCV's, so the world is mirrored (``y -> -y``) to make camera-to-world rigid:
  ``c2w = diag(1, -1, 1, 1) inv(extrinsic)``. Mirroring the whole world keeps every view consistent.
- Units: depth and translation are divided by ``units_per_metre`` (10: the scale that makes cars and
  people their real size, as measured by public MVS-Synth preprocessing; 1 keeps game units).
- Sky (``inf``), NaN and non-positive depth -> 0 (masked). Stored as 16-bit PNG in centimetres, so depth
  beyond 655 m is dropped. No official split (``split=`` is refused). Scene type ``outdoor``.
"""

from __future__ import annotations

import json
import logging
from functools import partial
from pathlib import Path

import numpy as np

from amb3r.errors import InputError
from amb3r.io.images import read_image

from .cli import parse_args, run_main
from .common import FrameRef, K_from, SceneJob, read_exr, run_conversion, select_scenes

log = logging.getLogger(__name__)

DEFAULTS = {
    "src": None,
    "out": None,
    "variant": "GTAV_720",
    "scenes": "",
    "split": "",
    "units_per_metre": 10.0,
    "stride": 1,
    "chunk": 64,
    "workers": 0,
    "image_format": "jpg",
    "fit": None,  # paper or [[W, H], ...]: frames stored for these training buckets
    "depth_format": None,  # png16 | npy16 (faster to decode, ~2x larger); None: the converter\'s
}
MIRROR_Y = np.diag([1.0, -1.0, 1.0, 1.0])  # GTA V's left-handed world -> a right-handed one


def pose_from_extrinsic(E: np.ndarray, units_per_metre: float) -> np.ndarray:
    """MVS-Synth world-to-camera ``E (4, 4)`` -> camera-to-world ``(4, 4)`` in metres, right-handed world.

    A proper rotation (not seen in the release) is kept as it is; NaN comes back for a singular E."""
    E = np.asarray(E, dtype=np.float64)
    if E.shape != (4, 4) or not np.isfinite(E).all() or abs(np.linalg.det(E[:3, :3])) < 1e-9:
        return np.full((4, 4), np.nan)
    c2w = np.linalg.inv(E)
    if np.linalg.det(c2w[:3, :3]) < 0:
        c2w = MIRROR_Y @ c2w
    c2w[:3, 3] /= units_per_metre
    return c2w


def sequence_frames(seq: Path, units_per_metre: float, stride: int) -> list[FrameRef]:
    frames = []
    for img in sorted((seq / "images").glob("*.png"))[::stride]:
        name = img.stem
        pose_path = seq / "poses" / f"{name}.json"
        pose, K = np.full((4, 4), np.nan), np.eye(3)
        try:  # a missing pose file is reported by the shared loop (extra_files); a broken one as a bad pose
            cam = json.loads(pose_path.read_text())
            pose = pose_from_extrinsic(np.array(cam["extrinsic"], dtype=np.float64), units_per_metre)
            K = K_from(float(cam["f_x"]), float(cam["f_y"]), float(cam["c_x"]), float(cam["c_y"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            if pose_path.is_file():
                log.warning("%s: unreadable pose file (%s)", pose_path, exc)
        frames.append(
            FrameRef(
                name,
                img,
                seq / "depths" / f"{name}.exr",
                K,
                pose,
                depth_scale=units_per_metre,
                extra_files=(pose_path,),
            )
        )
    return frames


def load_mvs_synth_frame(f: FrameRef) -> tuple[np.ndarray, np.ndarray, np.ndarray, None, int]:
    """RGB, planar depth in metres (sky / invalid -> 0), K, no mask, number of depth pixels masked."""
    rgb = read_image(f.rgb)
    raw = read_exr(f.depth)
    if raw.shape != rgb.shape[:2]:
        raise InputError(f"{f.depth}: depth {raw.shape} does not match the image {rgb.shape[:2]}")
    bad = ~np.isfinite(raw) | (raw <= 0)
    depth = np.where(bad, 0.0, raw / np.float32(f.depth_scale)).astype(np.float32)
    return rgb, depth, np.asarray(f.K, dtype=np.float64), None, int(bad.sum())


def find_root(src: Path, variant: str) -> Path:
    """The ``GTAV_<res>`` folder: ``src`` itself when it holds sequences, else ``src/variant`` (or the only
    ``GTAV_*`` folder there)."""
    if any((p / "poses").is_dir() for p in src.iterdir() if p.is_dir()):
        return src
    root = src / variant
    have = sorted(p for p in src.glob("GTAV_*") if p.is_dir())
    if not root.is_dir() and len(have) == 1:
        log.info("%s: using %s (the only resolution there)", src, have[0].name)
        return have[0]
    if not root.is_dir():
        names = [p.name for p in have]
        raise InputError(f"{src}: no MVS-Synth sequences and no {variant}/ (found {names or 'nothing'})")
    return root


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    if a["split"]:
        raise InputError("MVS-Synth has no official train/test split; leave split= out (all sequences)")
    if not src.is_dir():
        raise InputError(f"src={src} is not a folder")
    upm = float(a["units_per_metre"])
    if not upm > 0:
        raise InputError(f"units_per_metre={a['units_per_metre']} must be > 0")
    root = find_root(src, str(a["variant"]))
    seqs = {p.name: p for p in sorted(root.iterdir()) if (p / "images").is_dir() and (p / "poses").is_dir()}
    if not seqs:
        raise InputError(f"{root}: no MVS-Synth sequence (NNNN/images, NNNN/depths, NNNN/poses)")
    names = select_scenes(list(seqs), a["scenes"])
    jobs = [
        SceneJob(
            "mvssynth",
            f"{root.name}_{n}",
            "outdoor",
            partial(sequence_frames, seqs[n], upm, int(a["stride"])),
            out,
            int(a["chunk"]),
            str(a["image_format"]),
            store_depth_scale=100.0,
            loader=load_mvs_synth_frame,
        )
        for n in names
    ]
    summary = run_conversion(jobs, out, int(a["workers"]), desc="MVS-Synth sequences", fit=a["fit"],
                             depth_format=a["depth_format"])
    summary["units_per_metre"] = upm
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    run_main(main)
