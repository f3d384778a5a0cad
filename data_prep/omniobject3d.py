"""OmniObject3D (Wu et al. CVPR 2023), its Blender renders -> shards.
``python -m data_prep.omniobject3d src=DIR out=DIR [depth=auto|planar|ray scenes= stride=1 chunk=64
workers=0 image_format=jpg]``

Layout (``raw/blender_renders`` of the OpenXDLab release, one folder per object, unpacked):
``<object>/render/images/r_N.png`` (RGBA, transparent background), ``render/depths/r_N_depth.exr``
(Blender's depth pass; every colour channel holds it, the background is 65504 = half-float max or
more) and ``render/transforms.json`` (NeRF-synthetic style: ``camera_angle_x`` and ``frames`` of
``file_path`` + ``transform_matrix``, camera-to-world in Blender camera axes x right, y up, z back).
``src`` may be one object, a folder of objects, or a folder of category folders of objects.

- Intrinsics: ``f = W / (2 tan(camera_angle_x / 2))`` for both axes, principal point at the image centre
  ``((W - 1) / 2, (H - 1) / 2)`` in integer pixel centres.
- Pose: ``transform_matrix diag(1, -1, -1, 1)`` (Blender -> OpenCV camera axes).
- Depth: planar (``depth=planar``, as public feed-forward preprocessing reads these renders) or the
  distance along each ray (``depth=ray``: Cycles' depth pass), converted to planar. ``depth=auto`` (the
  default) reads the first object's first frame and its nearest view both ways and keeps the reading
  under which they agree (the summary's ``depth.check`` gives both errors). Background (alpha 0, 65504
  or more, not finite) -> 0. RGB is composited over white by alpha.
- The renders are of objects scaled to a normalised size, so the shards are ``metric: false`` (depth and
  poses in the renders' units) and depth is stored as float16 NPY. No official split (``split=`` is
  refused). Scene type ``object``.
"""

from __future__ import annotations

import json
import logging
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from amb3r.errors import InputError

from .cli import parse_args, run_main
from .common import FrameRef, K_from, SceneJob, ray_norms, read_exr, run_conversion, select_scenes

log = logging.getLogger(__name__)

DEFAULTS = {
    "src": None,
    "out": None,
    "depth": "auto",
    "split": "",
    "scenes": "",
    "stride": 1,
    "chunk": 64,
    "workers": 0,
    "image_format": "jpg",
    "fit": None,  # paper or [[W, H], ...]: frames stored for these training buckets
    "depth_format": None,  # png16 | npy16 (faster to decode, ~2x larger); None: the converter\'s
}
GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])
BACKGROUND = 65504.0  # half-float max: what the background's (huge) depth becomes in a half EXR


def _image_size(paths: list[Path]) -> tuple[int, int] | None:
    """(W, H) of the first readable image header among ``paths``."""
    from PIL import Image

    for p in paths:
        try:
            with Image.open(p) as im:
                return im.size
        except OSError:
            continue
    return None


def object_frames(render: Path, stride: int) -> list[FrameRef]:
    meta = json.loads((render / "transforms.json").read_text())
    fov = float(meta["camera_angle_x"])
    size = _image_size(sorted((render / "images").glob("*.png")))
    if size is None:
        raise InputError(f"{render / 'images'}: no readable image")
    K = K_from_fov(fov, *size)
    frames = []
    for fr in meta.get("frames", [])[::stride]:
        name = Path(str(fr["file_path"])).name
        if name.endswith(".png"):
            name = name[:-4]
        try:
            pose = np.asarray(fr["transform_matrix"], dtype=np.float64).reshape(4, 4) @ GL_TO_CV
        except (KeyError, ValueError, TypeError):
            pose = np.full((4, 4), np.nan)
        frames.append(
            FrameRef(
                name, render / "images" / f"{name}.png", render / "depths" / f"{name}_depth.exr", K, pose
            )
        )
    return frames


def K_from_fov(fov_x: float, width: int, height: int) -> np.ndarray:
    f = width / (2.0 * np.tan(fov_x / 2.0))
    return K_from(f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def load_omni_frame(f: FrameRef, ray: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, None, int]:
    """RGB over white, planar depth (background -> 0), K, no mask, number of depth pixels masked."""
    img = cv2.imread(str(f.rgb), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 3 or img.shape[2] not in (3, 4):
        raise InputError(f"{f.rgb}: unreadable colour image")
    if img.dtype != np.uint8:
        img = (img.astype(np.float64) / np.iinfo(img.dtype).max * 255).round().astype(np.uint8)
    h, w = img.shape[:2]
    alpha = img[..., 3].astype(np.float32) / 255 if img.shape[2] == 4 else np.ones((h, w), np.float32)
    rgb = img[..., 2::-1].astype(np.float32)  # BGR(A) -> RGB
    rgb = np.round(rgb * alpha[..., None] + 255.0 * (1 - alpha[..., None])).astype(np.uint8)
    raw = read_exr(f.depth, channels=("R", "Z", "Y", "V", "depth"))
    if raw.shape != (h, w):
        raise InputError(f"{f.depth}: depth {raw.shape} does not match the image {(h, w)}")
    K = np.asarray(f.K, dtype=np.float64)
    if not np.isclose(K[0, 2], (w - 1) / 2.0) or not np.isclose(K[1, 2], (h - 1) / 2.0):
        raise InputError(f"{f.rgb}: {w}x{h}, unlike the object's other renders")
    bad = ~np.isfinite(raw) | (raw <= 0) | (raw >= BACKGROUND) | (alpha == 0)
    depth = np.where(bad, 0.0, raw).astype(np.float64)
    if ray:
        depth = depth / ray_norms(K, w, h)
    return rgb, depth.astype(np.float32), K, None, int(bad.sum())


def _reprojection_error(a: tuple, b: tuple) -> float:
    """Median relative depth disagreement of view ``a``'s points seen in view ``b``; each view is
    ``(planar depth (H, W), K, camera-to-world)``. NaN when they share fewer than 50 pixels."""
    (da, Ka, Pa), (db, Kb, Pb) = a, b
    h, w = da.shape
    v, u = np.nonzero(da > 0)
    z = da[v, u]
    cam = np.stack([(u - Ka[0, 2]) / Ka[0, 0] * z, (v - Ka[1, 2]) / Ka[1, 1] * z, z], -1)
    X = cam @ Pa[:3, :3].T + Pa[:3, 3]
    xb = (X - Pb[:3, 3]) @ Pb[:3, :3]
    front = xb[:, 2] > 1e-6
    xb = xb[front]
    ub = Kb[0, 0] * xb[:, 0] / xb[:, 2] + Kb[0, 2]
    vb = Kb[1, 1] * xb[:, 1] / xb[:, 2] + Kb[1, 2]
    inside = (ub >= 0) & (ub < w - 1) & (vb >= 0) & (vb < h - 1)
    ub, vb, xb = ub[inside], vb[inside], xb[inside]
    u0, v0 = np.floor(ub).astype(np.int64), np.floor(vb).astype(np.int64)
    fu, fv = ub - u0, vb - v0
    n = np.stack([db[v0, u0], db[v0, u0 + 1], db[v0 + 1, u0], db[v0 + 1, u0 + 1]], -1)
    zb = n[:, 0] * (1 - fu) * (1 - fv) + n[:, 1] * fu * (1 - fv) + n[:, 2] * (1 - fu) * fv + n[:, 3] * fu * fv
    seen = (n.min(-1) > 0) & (n.max(-1) < 1.02 * n.min(-1))  # bilinear away from depth edges
    return float(np.median(np.abs(xb[seen, 2] - zb[seen]) / zb[seen]))


def detect_depth_kind(render: Path) -> tuple[str, dict[str, float]]:
    """``planar`` or ``ray``: which reading of the depth pass makes two nearby views of an object agree
    (median relative reprojection error of each), from its first frame and the frame nearest to it."""
    frames = [f for f in object_frames(render, 1) if f.rgb.is_file() and f.depth.is_file()]
    frames = [f for f in frames if np.isfinite(f.pose).all()]
    if len(frames) < 2:
        raise InputError(f"{render}: fewer than two frames to tell planar from ray depth")
    centres = np.array([f.pose[:3, 3] for f in frames])
    j = 1 + int(np.argmin(np.linalg.norm(centres[1:] - centres[0], axis=1)))
    views = [load_omni_frame(frames[i], ray=False) for i in (0, j)]
    errors = {}
    for kind in ("planar", "ray"):
        pair = []
        for f, (_, d, K, _, _) in zip((frames[0], frames[j]), views):
            h, w = d.shape
            pair.append((d / ray_norms(K, w, h) if kind == "ray" else d, K, f.pose))
        errors[kind] = _reprojection_error(*pair)
    if not all(np.isfinite(e) for e in errors.values()):
        raise InputError(f"{render}: frames 0 and {j} do not overlap; pass depth=planar or depth=ray")
    best = min(errors, key=errors.get)
    if max(errors.values()) < 2 * errors[best]:
        log.warning(
            "%s: planar and ray depth agree about equally well (%s); reading it as %s", render, errors, best
        )
    return best, errors


def find_objects(src: Path) -> dict[str, Path]:
    """{object name: its render/ folder} for ``src`` = an object, a folder of them, or of categories."""
    found = [src / "render"] if (src / "render" / "transforms.json").is_file() else []
    found = found or sorted(p.parent for p in src.glob("*/render/transforms.json"))
    found = found or sorted(p.parent for p in src.glob("*/*/render/transforms.json"))
    return {r.parent.name: r for r in found}


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    if a["split"]:
        raise InputError("OmniObject3D has no official train/test split; leave split= out (all objects)")
    if a["depth"] not in ("auto", "planar", "ray"):
        raise InputError(f"depth={a['depth']!r}: expected auto, planar or ray")
    if not src.is_dir():
        raise InputError(f"src={src} is not a folder")
    objects = find_objects(src)
    if not objects:
        raise InputError(f"{src}: no OmniObject3D render (<object>/render/transforms.json)")
    names = select_scenes(list(objects), a["scenes"])
    kind, check = str(a["depth"]), None
    if kind == "auto":  # the release is rendered one way: decide on the first object, apply to all
        kind, errors = detect_depth_kind(objects[names[0]])
        check = {"object": names[0], "median_reprojection_error": errors}
        log.info("OmniObject3D depth read as %s (%s)", kind, check)
    jobs = [
        SceneJob(
            "omniobject3d",
            n,
            "object",
            partial(object_frames, objects[n], int(a["stride"])),
            out,
            int(a["chunk"]),
            str(a["image_format"]),
            depth_format="npy16",
            metric=False,
            loader=partial(load_omni_frame, ray=kind == "ray"),
        )
        for n in names
    ]
    summary = run_conversion(jobs, out, int(a["workers"]), desc="OmniObject3D objects", fit=a["fit"],
                             depth_format=a["depth_format"])
    summary["depth"] = {"read_as": kind, "requested": a["depth"], "check": check}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    run_main(main)
