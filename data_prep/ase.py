"""Aria Synthetic Environments (ASE, Project Aria) -> shards.
``python -m data_prep.ase src=DIR out=DIR [scenes= size=512 focal=256 upright=true stride=1 chunk=64
workers=0 image_format=jpg]``

Layout (the official downloader's chunk ZIPs of ten scenes, extracted): ``src`` is one scene folder or a
folder of them (also ``src/train/<id>``), each with ``rgb/vignetteNNNNNNN.jpg`` (704x704 fisheye RGB,
stored as the sensor is mounted: turned 90°), ``depth/depthNNNNNNN.png`` (16-bit, millimetres **along
each pixel's ray**, 0 = none), ``instances/`` (not used) and ``trajectory.csv`` (MPS trajectory
columns; ``tx/ty/tz_world_device``, ``qx/qy/qz/qw_world_device``, ``tracking_timestamp_us``; row ``k``
is frame ``k``). The camera is the same for every scene: projectaria_tools' ASE RGB calibration
(Fisheye624, and the camera's pose in the device frame), written out below.

Each frame is resampled to a virtual pinhole camera with the same centre: ``size x size`` pixels, focal
``focal`` px, principal point at the centre, turned 90° clockwise so the image is upright
(``upright=false`` keeps the stored orientation). Per output pixel the ray is projected with the
Fisheye624 model; RGB is sampled bilinearly; the ray distance bilinearly where the 4 neighbours are valid
and within 5 % of each other, else from the nearest pixel (depth edges), then made planar
``z = distance / |K^-1 (u, v, 1)|`` and stored in millimetres. Pose: ``T_world_device T_device_camera
R_virtual`` (OpenCV axes, metres). Scene type ``indoor``. Only the training release has depth; a scene
without ``depth/`` is refused and reported. See docs/data_format.md, "Aria Synthetic Environments".
"""

from __future__ import annotations

import csv
import functools
import json
import logging
import re
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from amb3r.errors import InputError
from amb3r.io.images import read_image

from .cli import parse_args, run_main
from .common import FrameRef, K_from, SceneJob, quat_wxyz_to_matrix, ray_norms, run_conversion, select_scenes

log = logging.getLogger(__name__)

DEFAULTS = {
    "src": None,
    "out": None,
    "scenes": "",
    "size": 512,
    "focal": 256.0,
    "upright": True,
    "stride": 1,
    "chunk": 64,
    "workers": 0,
    "image_format": "jpg",
    "fit": None,  # paper or [[W, H], ...]: frames stored for these training buckets
    "depth_format": None,  # png16 | npy16 (faster to decode, ~2x larger); None: the converter\'s
}

# projectaria_tools, ASE RGB calibration at 704x704 (AseCalibrationProvider): Fisheye624 parameters
# [f, cx, cy, k0..k5, p0, p1, s0..s3] and the camera's pose in the device frame (w, x, y, z; metres)
ASE_SIZE = 704
FISHEYE624 = np.array(
    [
        297.6375381033778, 357.6599197217746, 349.1922497127481,
        0.3650890375644368, -0.1738082418112771, -0.7534945484033189,
        2.434788882752295, -2.57786220300886, 0.8788483538598834,
        0.0008005198595407136, -0.000294237814554143,
        0.0, 0.0, 0.0, 0.0,
    ]
)  # fmt: skip
VALID_RADIUS = 1415.0 / 4.0  # px around the principal point: the lens' image circle
Q_DEVICE_CAMERA = (0.9441858687689326, 0.32640934382849085, 0.029274992008313648, 0.033361059956531547)
T_DEVICE_CAMERA = (-0.007530096566173914, -0.01090854984158026, -0.003598063315542823)
# the upright virtual camera in the stored camera's frame: its x axis is the stored image's up (-y)
R_UPRIGHT = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
EDGE_TOL = 0.05
TRAJ_COLUMNS = ("tx_world_device", "ty_world_device", "tz_world_device")
QUAT_COLUMNS = ("qx_world_device", "qy_world_device", "qz_world_device", "qw_world_device")


def T_device_camera() -> np.ndarray:
    """The ASE RGB camera's pose in the device frame ``(4, 4)`` (camera axes: OpenCV-like, x right, y
    down, z forward, of the stored image)."""
    T = np.eye(4)
    T[:3, :3] = quat_wxyz_to_matrix(Q_DEVICE_CAMERA)
    T[:3, 3] = T_DEVICE_CAMERA
    return T


def fisheye624_project(p: np.ndarray, params: np.ndarray = FISHEYE624) -> np.ndarray:
    """Pixels ``(..., 2)`` of camera-frame points or rays ``p (..., 3)`` under projectaria_tools'
    Fisheye624 model (one focal length): ``theta = atan2(|(x, y)|, z)``, ``theta_d = theta (1 + k0
    theta^2 + ... + k5 theta^12)``, ``(xr, yr) = theta_d (x, y) / |(x, y)|``, then tangential (p0, p1)
    and thin-prism (s0..s3) terms of ``rd^2 = xr^2 + yr^2``, ``u = f u_d + cx``, ``v = f v_d + cy``."""
    f, cx, cy = params[:3]
    k, (p0, p1), s = params[3:9], params[9:11], params[11:15]
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    r = np.hypot(x, y)
    th = np.arctan2(r, z)
    th2 = th * th
    poly, t = np.ones_like(th), np.ones_like(th)
    for ki in k:
        t = t * th2
        poly = poly + ki * t
    scale = np.where(r > 1e-12, th * poly / np.maximum(r, 1e-12), 1.0 / np.where(z > 0, z, 1.0))
    xr, yr = scale * x, scale * y
    rd2 = xr * xr + yr * yr
    ud = xr + (2 * xr * xr + rd2) * p0 + 2 * xr * yr * p1 + s[0] * rd2 + s[1] * rd2 * rd2
    vd = yr + (2 * yr * yr + rd2) * p1 + 2 * xr * yr * p0 + s[2] * rd2 + s[3] * rd2 * rd2
    return np.stack([f * ud + cx, f * vd + cy], axis=-1)


def virtual_camera(size: int, focal: float, upright: bool) -> tuple[np.ndarray, np.ndarray]:
    """``K (3, 3)`` of the virtual pinhole and ``R (3, 3)``: its axes in the stored camera's frame."""
    c = (size - 1) / 2.0
    return K_from(focal, focal, c, c), (R_UPRIGHT if upright else np.eye(3))


@functools.lru_cache(maxsize=4)
def fisheye_maps(size: int, focal: float, upright: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each virtual pixel samples the stored image: ``map_x, map_y (size, size)`` float32 (-1 off
    the image circle), and ``|K^-1 (u, v, 1)| (size, size)``."""
    K, R = virtual_camera(size, focal, upright)
    v, u = np.mgrid[0:size, 0:size].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    uv = fisheye624_project(rays @ R.T)
    inside = np.hypot(uv[..., 0] - FISHEYE624[1], uv[..., 1] - FISHEYE624[2]) <= VALID_RADIUS
    inside &= (
        (uv[..., 0] >= 0) & (uv[..., 1] >= 0) & (uv[..., 0] <= ASE_SIZE - 1) & (uv[..., 1] <= ASE_SIZE - 1)
    )
    mx = np.where(inside, uv[..., 0], -1).astype(np.float32)
    my = np.where(inside, uv[..., 1], -1).astype(np.float32)
    return mx, my, ray_norms(K, size, size)


def sample_distance(dist: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """Ray distance ``dist (H, W)`` float32 (0 = none) at sub-pixel ``(mx, my)``: bilinear where the 4
    neighbours are valid and within ``EDGE_TOL`` of each other, else the nearest pixel; 0 where ``mx < 0``.

    With OpenCV's remap (sub-pixel positions to 1/32 px): the 2x2 neighbourhoods' minimum and maximum are
    an erosion and a dilation anchored at the top-left pixel, read at ``floor(mx), floor(my)``."""
    dist = np.ascontiguousarray(dist, dtype=np.float32)
    ok = mx >= 0
    k = np.ones((2, 2), np.uint8)
    lo = cv2.erode(dist, k, anchor=(0, 0), borderType=cv2.BORDER_REPLICATE)
    hi = cv2.dilate(dist, k, anchor=(0, 0), borderType=cv2.BORDER_REPLICATE)
    fx, fy = np.floor(mx), np.floor(my)
    lo = cv2.remap(lo, fx, fy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    hi = cv2.remap(hi, fx, fy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    bil = cv2.remap(dist, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    near = cv2.remap(dist, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    smooth = (lo > 0) & (hi <= (1 + EDGE_TOL) * lo)
    return np.where(ok, np.where(smooth, bil, near), 0.0).astype(np.float32)


def load_ase_frame(
    f: FrameRef, size: int, focal: float, upright: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, int]:
    """The frame resampled to the virtual pinhole: RGB, planar depth (metres, 0 = none), K, no mask,
    number of output pixels without depth."""
    rgb = read_image(f.rgb)
    raw = cv2.imread(str(f.depth), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2 or raw.dtype != np.uint16:
        raise InputError(f"{f.depth}: not a 16-bit depth PNG")
    if rgb.shape[:2] != (ASE_SIZE, ASE_SIZE) or raw.shape != (ASE_SIZE, ASE_SIZE):
        raise InputError(f"{f.rgb}: {rgb.shape[:2]} / depth {raw.shape}; the ASE calibration is for 704x704")
    mx, my, norms = fisheye_maps(size, focal, upright)
    out_rgb = cv2.remap(rgb, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    dist = sample_distance(raw.astype(np.float32) / np.float32(1000.0), mx, my)
    depth = (dist / norms).astype(np.float32)  # norms float64: the division is exact enough
    K, _ = virtual_camera(size, focal, upright)
    return out_rgb, depth, K, None, int((depth <= 0).sum())


def read_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``trajectory.csv`` -> (world-from-device ``(N, 4, 4)``, timestamps ``(N,)`` s); a malformed row
    gives a NaN pose."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise InputError(f"{path}: empty trajectory")
    head = [h.strip() for h in rows[0]]
    try:
        cols = [head.index(c) for c in (*TRAJ_COLUMNS, *QUAT_COLUMNS)]
        tcol = head.index("tracking_timestamp_us")
    except ValueError:  # no header names: MPS column order (uid, t_us, utc_ns, tx ty tz, qx qy qz qw)
        cols, tcol = list(range(3, 10)), 1
    poses, stamps = [], []
    for r in rows[1:]:
        T = np.full((4, 4), np.nan)
        t = np.nan
        try:
            tx, ty, tz, qx, qy, qz, qw = (float(r[c]) for c in cols)
            T = np.eye(4)
            T[:3, :3] = quat_wxyz_to_matrix((qw, qx, qy, qz))
            T[:3, 3] = (tx, ty, tz)
            t = float(r[tcol]) / 1e6
        except (ValueError, IndexError):
            pass
        poses.append(T)
        stamps.append(t)
    return np.array(poses).reshape(-1, 4, 4), np.array(stamps)


def scene_frames(scene: Path, stride: int, upright: bool) -> list[FrameRef]:
    poses, stamps = read_trajectory(scene / "trajectory.csv")
    ids = sorted(
        int(m.group(1)) for p in (scene / "rgb").glob("vignette*.jpg") if (m := re.search(r"(\d+)", p.stem))
    )
    R = np.eye(4)
    R[:3, :3] = R_UPRIGHT if upright else np.eye(3)
    cam = T_device_camera() @ R
    frames = []
    for k in ids[::stride]:
        pose = poses[k] @ cam if k < len(poses) else np.full((4, 4), np.nan)
        ts = float(stamps[k]) if k < len(stamps) and np.isfinite(stamps[k]) else None
        frames.append(
            FrameRef(
                f"{k:07d}",
                scene / "rgb" / f"vignette{k:07d}.jpg",
                scene / "depth" / f"depth{k:07d}.png",
                np.eye(3),  # the loader returns the virtual camera's K
                pose,
                ts,
            )
        )
    return frames


def find_scenes(src: Path) -> dict[str, Path]:
    if (src / "trajectory.csv").is_file():
        return {src.name: src}
    found = sorted(p.parent for p in src.glob("*/trajectory.csv"))
    found = found or sorted(p.parent for p in src.glob("*/*/trajectory.csv"))
    return {p.name: p for p in found}


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    if not src.is_dir():
        raise InputError(f"src={src} is not a folder")
    size, focal, upright = int(a["size"]), float(a["focal"]), bool(a["upright"])
    if size < 8 or not focal > 0:
        raise InputError(f"size={size} focal={focal}: the virtual pinhole needs size >= 8 and focal > 0")
    mx, _, _ = fisheye_maps(size, focal, upright)
    if (mx < 0).mean() > 0.01:
        raise InputError(
            f"size={size} focal={focal}: {100 * (mx < 0).mean():.0f}% of the virtual image lies outside the "
            "fisheye's image circle; raise focal or lower size"
        )
    scenes = find_scenes(src)
    if not scenes:
        raise InputError(f"{src}: no ASE scene (<scene>/trajectory.csv with rgb/ and depth/)")
    refused = [
        f"{n}: no depth/ (ASE's test release has none); scene not converted"
        for n, p in scenes.items()
        if not (p / "depth").is_dir()
    ]
    names = select_scenes([n for n, p in scenes.items() if (p / "depth").is_dir()], a["scenes"])
    if not names:
        raise InputError(f"{src}: no ASE scene with depth to convert; {'; '.join(refused)}")
    jobs = [
        SceneJob(
            "aria",
            n,
            "indoor",
            partial(scene_frames, scenes[n], int(a["stride"]), upright),
            out,
            int(a["chunk"]),
            str(a["image_format"]),
            loader=partial(load_ase_frame, size=size, focal=focal, upright=upright),
        )
        for n in names
    ]
    summary = run_conversion(jobs, out, int(a["workers"]), desc="ASE scenes", fit=a["fit"],
                             depth_format=a["depth_format"])
    summary["scenes_failed"] += [{"error": m} for m in refused]
    summary["virtual_camera"] = {"size": size, "focal": focal, "upright": upright}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    run_main(main)
