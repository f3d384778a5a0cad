"""COLMAP sparse models: reader and writer, text (``*.txt``) and binary (``*.bin``).

A model is three tables: cameras (intrinsics), images (world-to-camera pose as a scalar-first
quaternion ``qw qx qy qz`` + translation, camera id, image name relative to the images folder, 2-D
observations) and points3D (xyz, colour, error, track). Poses here follow COLMAP: world-to-camera.
Helpers convert to and from the project's camera-to-world ``(4, 4)`` poses and ``(3, 3)`` intrinsics.

Pixel convention: the project (VGGT, OpenCV, the synthetic renderer) puts pixel centres at integer
coordinates; COLMAP puts them at +0.5 (the image spans [0, W] x [0, H]). The helpers shift the principal
point by half a pixel at this boundary — :func:`pinhole_camera` adds 0.5, :meth:`Camera.K` subtracts it —
so models written here are exact for COLMAP, nerfstudio and Gaussian-splatting tools, and read back
unchanged. ``Camera.params`` always holds COLMAP's values.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from amb3r.errors import DataError, InputError
from amb3r.geometry.rotations import matrix_to_quaternion, quaternion_to_matrix
from amb3r.utils.files import atomic_write_bytes

# model name -> (id, number of params)
CAMERA_MODELS: dict[str, tuple[int, int]] = {
    "SIMPLE_PINHOLE": (0, 3),
    "PINHOLE": (1, 4),
    "SIMPLE_RADIAL": (2, 4),
    "RADIAL": (3, 5),
    "OPENCV": (4, 8),
    "OPENCV_FISHEYE": (5, 8),
    "FULL_OPENCV": (6, 12),
    "FOV": (7, 5),
    "SIMPLE_RADIAL_FISHEYE": (8, 4),
    "RADIAL_FISHEYE": (9, 5),
    "THIN_PRISM_FISHEYE": (10, 12),
}
_MODEL_BY_ID = {v[0]: k for k, v in CAMERA_MODELS.items()}


@dataclass
class Camera:
    id: int
    model: str
    width: int
    height: int
    params: np.ndarray  # (n,) float64, COLMAP order (e.g. PINHOLE: fx fy cx cy)

    def K(self) -> np.ndarray:
        """Pinhole part as ``(3, 3)`` in the project's convention (pixel centres at integers)."""
        p = self.params
        if self.model in (
            "SIMPLE_PINHOLE",
            "SIMPLE_RADIAL",
            "RADIAL",
            "FOV",
            "SIMPLE_RADIAL_FISHEYE",
            "RADIAL_FISHEYE",
        ):
            fx = fy = p[0]
            cx, cy = p[1], p[2]
        else:
            fx, fy, cx, cy = p[:4]
        cx, cy = cx - 0.5, cy - 0.5
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)


@dataclass
class ColmapImage:
    id: int
    qvec: np.ndarray  # (4,) w x y z, world-to-camera rotation
    tvec: np.ndarray  # (3,) world-to-camera translation
    camera_id: int
    name: str
    xys: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (n, 2)
    point3D_ids: np.ndarray = field(default_factory=lambda: np.zeros((0,), dtype=np.int64))  # (n,), -1 = none

    def extrinsic(self) -> np.ndarray:
        """World-to-camera ``(4, 4)``."""
        E = np.eye(4)
        w, x, y, z = self.qvec
        E[:3, :3] = quaternion_to_matrix(np.array([x, y, z, w], dtype=np.float64))
        E[:3, 3] = self.tvec
        return E

    def pose(self) -> np.ndarray:
        """Camera-to-world ``(4, 4)``."""
        return np.linalg.inv(self.extrinsic())


@dataclass
class Point3D:
    id: int
    xyz: np.ndarray  # (3,)
    rgb: np.ndarray  # (3,) uint8
    error: float = 0.0
    image_ids: np.ndarray = field(default_factory=lambda: np.zeros((0,), dtype=np.int64))
    point2D_idxs: np.ndarray = field(default_factory=lambda: np.zeros((0,), dtype=np.int64))


@dataclass
class ColmapModel:
    cameras: dict[int, Camera] = field(default_factory=dict)
    images: dict[int, ColmapImage] = field(default_factory=dict)
    points3D: dict[int, Point3D] = field(default_factory=dict)


def image_from_pose(image_id: int, pose_c2w: np.ndarray, camera_id: int, name: str) -> ColmapImage:
    """A ``ColmapImage`` from a camera-to-world ``(4, 4)`` pose."""
    E = np.linalg.inv(np.asarray(pose_c2w, dtype=np.float64))
    x, y, z, w = matrix_to_quaternion(E[:3, :3], normalize=True)  # w >= 0, as COLMAP writes them
    q = np.array([w, x, y, z])
    return ColmapImage(image_id, q, E[:3, 3].copy(), camera_id, name)


def pinhole_camera(camera_id: int, K: np.ndarray, width: int, height: int) -> Camera:
    """A PINHOLE camera from ``(3, 3)`` intrinsics in the project's convention (see the module doc)."""
    K = np.asarray(K, dtype=np.float64)
    return Camera(
        camera_id,
        "PINHOLE",
        int(width),
        int(height),
        np.array([K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5]),
    )


# ----------------------------------------------------------------------------------------------- text


def _data_lines(path: Path) -> list[str]:
    if not path.is_file():
        raise InputError(f"COLMAP file not found: {path}")
    return [ln.strip() for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def _read_cameras_text(path: Path) -> dict[int, Camera]:
    cams = {}
    for ln in _data_lines(path):
        f = ln.split()
        if f[1] not in CAMERA_MODELS:
            raise DataError(f"{path}: unknown camera model {f[1]!r}")
        cams[int(f[0])] = Camera(int(f[0]), f[1], int(f[2]), int(f[3]), np.array(f[4:], dtype=np.float64))
    return cams


def _read_images_text(path: Path) -> dict[int, ColmapImage]:
    if not path.is_file():
        raise InputError(f"COLMAP file not found: {path}")
    # the points2D line may be empty, so blank lines count here; only comments are dropped
    lines = [ln.rstrip("\n") for ln in path.read_text().splitlines() if not ln.startswith("#")]
    while lines and not lines[-1].strip():
        lines.pop()
    images = {}
    i = 0
    while i < len(lines):
        if not lines[i].strip():
            i += 1
            continue
        f = lines[i].split()
        name = " ".join(f[9:])  # names may contain spaces
        pts = lines[i + 1].split() if i + 1 < len(lines) else []
        arr = np.array(pts, dtype=np.float64).reshape(-1, 3)
        images[int(f[0])] = ColmapImage(
            int(f[0]),
            np.array(f[1:5], dtype=np.float64),
            np.array(f[5:8], dtype=np.float64),
            int(f[8]),
            name,
            arr[:, :2].copy(),
            arr[:, 2].astype(np.int64),
        )
        i += 2
    return images


def _read_points_text(path: Path) -> dict[int, Point3D]:
    pts = {}
    for ln in _data_lines(path):
        f = ln.split()
        track = np.array(f[8:], dtype=np.int64).reshape(-1, 2)
        pts[int(f[0])] = Point3D(
            int(f[0]),
            np.array(f[1:4], dtype=np.float64),
            np.array(f[4:7], dtype=np.uint8),
            float(f[7]),
            track[:, 0].copy(),
            track[:, 1].copy(),
        )
    return pts


def _write_text(model: ColmapModel, folder: Path) -> None:
    cam_lines = [
        "# Camera list with one line of data per camera:",
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
        f"# Number of cameras: {len(model.cameras)}",
    ]
    for c in model.cameras.values():
        cam_lines.append(
            " ".join([str(c.id), c.model, str(c.width), str(c.height)] + [repr(float(p)) for p in c.params])
        )
    img_lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
        f"# Number of images: {len(model.images)}",
    ]
    for im in model.images.values():
        img_lines.append(
            " ".join(
                [str(im.id)] + [repr(float(v)) for v in (*im.qvec, *im.tvec)] + [str(im.camera_id), im.name]
            )
        )
        img_lines.append(
            " ".join(
                f"{x!r} {y!r} {int(p)}" for (x, y), p in zip(im.xys.astype(float).tolist(), im.point3D_ids)
            )
        )
    pt_lines = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
        f"# Number of points: {len(model.points3D)}",
    ]
    for p in model.points3D.values():
        track = " ".join(f"{int(a)} {int(b)}" for a, b in zip(p.image_ids, p.point2D_idxs))
        pt_lines.append(
            " ".join(
                [str(p.id)]
                + [repr(float(v)) for v in p.xyz]
                + [str(int(v)) for v in p.rgb]
                + [repr(float(p.error))]
            )
            + (" " + track if track else "")
        )
    for name, lines in (("cameras.txt", cam_lines), ("images.txt", img_lines), ("points3D.txt", pt_lines)):
        atomic_write_bytes(folder / name, ("\n".join(lines) + "\n").encode())


# --------------------------------------------------------------------------------------------- binary


class _Reader:
    def __init__(self, path: Path):
        if not path.is_file():
            raise InputError(f"COLMAP file not found: {path}")
        self.path, self.data, self.pos = path, path.read_bytes(), 0

    def read(self, fmt: str):
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.data):
            raise DataError(f"{self.path}: truncated binary COLMAP file at byte {self.pos}")
        out = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += size
        return out

    def read_string(self) -> str:
        end = self.data.find(b"\x00", self.pos)
        if end < 0:
            raise DataError(f"{self.path}: unterminated image name at byte {self.pos}")
        s = self.data[self.pos : end].decode("utf-8")
        self.pos = end + 1
        return s


def _read_cameras_bin(path: Path) -> dict[int, Camera]:
    r = _Reader(path)
    cams = {}
    for _ in range(r.read("Q")[0]):
        cid, mid, w, h = r.read("iiQQ")
        if mid not in _MODEL_BY_ID:
            raise DataError(f"{path}: unknown camera model id {mid}")
        model = _MODEL_BY_ID[mid]
        params = np.array(r.read("d" * CAMERA_MODELS[model][1]))
        cams[cid] = Camera(cid, model, w, h, params)
    return cams


def _read_images_bin(path: Path) -> dict[int, ColmapImage]:
    r = _Reader(path)
    images = {}
    for _ in range(r.read("Q")[0]):
        vals = r.read("i7di")
        name = r.read_string()
        n = r.read("Q")[0]
        obs = np.array(r.read("ddq" * n), dtype=np.float64).reshape(-1, 3) if n else np.zeros((0, 3))
        images[vals[0]] = ColmapImage(
            vals[0],
            np.array(vals[1:5]),
            np.array(vals[5:8]),
            vals[8],
            name,
            obs[:, :2].copy(),
            obs[:, 2].astype(np.int64),
        )
    return images


def _read_points_bin(path: Path) -> dict[int, Point3D]:
    r = _Reader(path)
    pts = {}
    for _ in range(r.read("Q")[0]):
        vals = r.read("Q3d3BdQ")
        n = vals[-1]
        track = np.array(r.read("ii" * n), dtype=np.int64).reshape(-1, 2) if n else np.zeros((0, 2), np.int64)
        pts[vals[0]] = Point3D(
            vals[0],
            np.array(vals[1:4]),
            np.array(vals[4:7], dtype=np.uint8),
            vals[7],
            track[:, 0].copy(),
            track[:, 1].copy(),
        )
    return pts


def _write_bin(model: ColmapModel, folder: Path) -> None:
    out = [struct.pack("<Q", len(model.cameras))]
    for c in model.cameras.values():
        mid, n = CAMERA_MODELS[c.model]
        if len(c.params) != n:
            raise InputError(f"camera {c.id}: model {c.model} takes {n} params, got {len(c.params)}")
        out.append(struct.pack("<iiQQ", c.id, mid, c.width, c.height) + struct.pack(f"<{n}d", *c.params))
    atomic_write_bytes(folder / "cameras.bin", b"".join(out))
    out = [struct.pack("<Q", len(model.images))]
    for im in model.images.values():
        out.append(struct.pack("<i7di", im.id, *im.qvec, *im.tvec, im.camera_id) + im.name.encode() + b"\x00")
        out.append(struct.pack("<Q", len(im.xys)))
        for (x, y), p in zip(im.xys, im.point3D_ids):
            out.append(struct.pack("<ddq", x, y, int(p)))
    atomic_write_bytes(folder / "images.bin", b"".join(out))
    out = [struct.pack("<Q", len(model.points3D))]
    for p in model.points3D.values():
        out.append(struct.pack("<Q3d3BdQ", p.id, *p.xyz, *[int(v) for v in p.rgb], p.error, len(p.image_ids)))
        for a, b in zip(p.image_ids, p.point2D_idxs):
            out.append(struct.pack("<ii", int(a), int(b)))
    atomic_write_bytes(folder / "points3D.bin", b"".join(out))


# ----------------------------------------------------------------------------------------------- API


def write_model(model: ColmapModel, folder: str | Path, binary: bool = False) -> None:
    """Write ``cameras``, ``images``, ``points3D`` as ``.txt`` (default) or ``.bin`` into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (_write_bin if binary else _write_text)(model, folder)


def read_model(folder: str | Path) -> ColmapModel:
    """Read a COLMAP model folder; binary files are preferred when both kinds are present."""
    folder = Path(folder)
    if (folder / "cameras.bin").is_file():
        return ColmapModel(
            _read_cameras_bin(folder / "cameras.bin"),
            _read_images_bin(folder / "images.bin"),
            _read_points_bin(folder / "points3D.bin") if (folder / "points3D.bin").is_file() else {},
        )
    if (folder / "cameras.txt").is_file():
        return ColmapModel(
            _read_cameras_text(folder / "cameras.txt"),
            _read_images_text(folder / "images.txt"),
            _read_points_text(folder / "points3D.txt") if (folder / "points3D.txt").is_file() else {},
        )
    raise InputError(
        f"no COLMAP model in {folder} (expected cameras.txt/.bin, images.txt/.bin, points3D.txt/.bin)"
    )


def model_from_poses(
    names: list[str],
    poses_c2w: np.ndarray,
    Ks: np.ndarray,
    width: int,
    height: int,
    points: np.ndarray | None = None,
    colors: np.ndarray | None = None,
) -> ColmapModel:
    """A model with one PINHOLE camera per distinct K, images named ``names`` (relative to the images
    folder) at camera-to-world ``poses_c2w (N, 4, 4)`` with intrinsics ``Ks (N, 3, 3)``; optional points."""
    model = ColmapModel()
    cam_ids: dict[tuple, int] = {}
    for i, (name, pose, K) in enumerate(zip(names, poses_c2w, Ks), start=1):
        key = tuple(np.round(np.asarray(K)[[0, 1, 0, 1], [0, 1, 2, 2]], 9))
        if key not in cam_ids:
            cam_ids[key] = len(cam_ids) + 1
            model.cameras[cam_ids[key]] = pinhole_camera(cam_ids[key], K, width, height)
        model.images[i] = image_from_pose(i, pose, cam_ids[key], name)
    if points is not None:
        colors = np.full((len(points), 3), 128, np.uint8) if colors is None else colors
        for j, (p, c) in enumerate(zip(points, colors), start=1):
            model.points3D[j] = Point3D(j, np.asarray(p, dtype=np.float64), np.asarray(c, dtype=np.uint8))
    return model


def read_cameras(path: str | Path) -> dict[int, Camera]:
    """The cameras of a ``cameras.txt`` / ``cameras.bin`` file, or of the model folder holding one."""
    path = Path(path)
    if path.is_dir():
        path = path / "cameras.bin" if (path / "cameras.bin").is_file() else path / "cameras.txt"
    if path.suffix == ".bin":
        return _read_cameras_bin(path)
    return _read_cameras_text(path)
