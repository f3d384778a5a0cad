"""Waymo Open Dataset (perception, v1.x TFRecords) -> shards.
``python -m data_prep.waymo src=DIR out=DIR [split=training cameras=FRONT,... scenes= workers=0 chunk=64
image_format=jpg max_depth=250 verify_crc=false]``

Layout (as downloaded from waymo.com/open, the extracted ``training_*.tar`` / ``validation_*.tar``):
``src/{training,validation,testing}/segment-<name>_with_camera_labels.tfrecord``; ``src`` may also be one
split folder or hold the ``.tfrecord`` files directly. Each record is one ``waymo.open_dataset.Frame``
(``dataset.proto``), read here by a small reader of the TFRecord framing and the protobuf wire format of
the public schema, so neither TensorFlow nor the ``waymo-open-dataset`` package is needed.

Conversion (one shard job per segment and camera; scene type ``driving``; metric):
- RGB: the camera's JPEG, undistorted with its ``[f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3]`` (OpenCV's
  model) onto the pinhole ``K = [[f_u, 0, c_u], [0, f_v, c_v], [0, 0, 1]]`` at the same size; pixels
  with no source (outside the distorted image) are masked.
- pose: ``CameraImage.pose`` (vehicle-to-world at the image time; ``Frame.pose`` when absent) @
  ``CameraCalibration.extrinsic`` (camera-to-vehicle, camera axes x forward, y left, z up) @ the fixed
  turn from OpenCV axes (x right, y down, z forward).
- depth: sparse LiDAR. Every laser's first-return range image is turned into points (row ``i`` is the
  ``i``-th highest beam inclination, column ``j`` the vehicle-frame azimuth ``(1 - 2 (j + 0.5) / W) pi``;
  the TOP laser's per-pixel ``range_image_pose`` places each point at its own capture time, the others
  use ``Frame.pose``), projected with the pinhole ``K`` into the undistorted image, nearest point per pixel.
  Pixels without a point are 0 and masked; nothing is interpolated. Depths beyond ``max_depth`` are
  dropped. Stored as 16-bit PNG with ``depth_scale`` 256 (at most 256 m).
- split: the release's folders; ``split=`` picks one (default ``training``).
A record past a corrupt point of a file (bad length CRC, truncation) and the frames it would have held
are reported in the summary and skipped; a frame whose JPEG or protobuf is broken is skipped alone.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from amb3r.errors import InputError

from .cli import parse_args, run_main
from .common import FrameRef, K_from, SceneJob, run_conversion

DEFAULTS = {
    "src": None,
    "out": None,
    "split": "training",
    "cameras": "FRONT,FRONT_LEFT,FRONT_RIGHT,SIDE_LEFT,SIDE_RIGHT",
    "scenes": "",
    "chunk": 64,
    "workers": 0,
    "image_format": "jpg",
    "fit": None,  # paper or [[W, H], ...]: frames stored for these training buckets
    "depth_format": None,  # png16 | npy16 (faster to decode, ~2x larger); None: the converter\'s
    "max_depth": 250.0,
    "verify_crc": False,
}
SPLITS = ("training", "validation", "testing")
CAMERAS = {"FRONT": 1, "FRONT_LEFT": 2, "FRONT_RIGHT": 3, "SIDE_LEFT": 4, "SIDE_RIGHT": 5}
DEPTH_SCALE = 256.0  # PNG value per metre: 3.9 mm steps up to 256 m (the TOP LiDAR reaches ~75 m)
MIN_DEPTH = 0.1
# columns: the OpenCV camera axes (x right, y down, z forward) in Waymo camera axes (x fwd, y left, z up)
CV_TO_WAYMO = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


class RecordError(Exception):
    """A TFRecord file is corrupt or truncated from ``offset`` on."""

    def __init__(self, offset: int, why: str):
        super().__init__(f"corrupt TFRecord at byte {offset}: {why}")
        self.offset = offset


# ------------------------------------------------------------------------------------------ TFRecord


def _crc32c_table() -> list[int]:
    table = []
    for n in range(256):
        c = n
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_CRC_TABLE = _crc32c_table()


def crc32c(data: bytes) -> int:
    """CRC-32C (Castagnoli) of ``data``; pure Python (about 10 MB/s), or ``crc32c``/``google_crc32c``."""
    try:
        import google_crc32c

        return int(google_crc32c.value(bytes(data)))
    except ImportError:
        pass
    c = 0xFFFFFFFF
    t = _CRC_TABLE
    for b in bytes(data):
        c = t[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def masked_crc(data: bytes) -> int:
    """TFRecord's masked CRC: rotate right by 15 bits and add 0xa282ead8."""
    c = crc32c(data)
    return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def iter_records(path: Path, verify_data: bool = False) -> Iterator[tuple[int, bytes]]:
    """``(offset, payload)`` of every record: ``u64 length, u32 masked_crc(length), data, u32
    masked_crc(data)``, little-endian. The length CRC is always checked (it guards the framing); the data
    CRC only with ``verify_data``. Raises :class:`RecordError` at the first corrupt record."""
    with open(path, "rb") as fh:
        size = fh.seek(0, 2)
        fh.seek(0)
        off = 0
        while off < size:
            head = fh.read(12)
            if len(head) < 12:
                raise RecordError(off, "truncated record header")
            (n,) = struct.unpack("<Q", head[:8])
            (lcrc,) = struct.unpack("<I", head[8:])
            if masked_crc(head[:8]) != lcrc:
                raise RecordError(off, "length CRC mismatch")
            if off + 16 + n > size:
                raise RecordError(off, f"record of {n} bytes runs past the end of the file")
            data = fh.read(n)
            (dcrc,) = struct.unpack("<I", fh.read(4))
            if verify_data and masked_crc(data) != dcrc:
                raise RecordError(off, "data CRC mismatch")
            yield off, data
            off += 16 + n


def read_record(path: Path, offset: int) -> bytes:
    with open(path, "rb") as fh:
        fh.seek(offset)
        (n,) = struct.unpack("<Q", fh.read(8))
        fh.seek(4, 1)
        data = fh.read(n)
    if len(data) != n:
        raise InputError(f"{path}: record at byte {offset} is truncated")
    return data


# ----------------------------------------------------------------------------- protobuf wire format


def pb_fields(buf: bytes | memoryview) -> dict[int, list]:
    """Top-level fields of one protobuf message: ``{number: [value, ...]}``. Varints become ints,
    length-delimited fields memoryviews (nested messages, bytes, packed arrays), fixed64/fixed32 their
    raw 8/4 bytes. Raises ValueError on malformed input."""
    mv = memoryview(buf)
    out: dict[int, list] = {}
    i, n = 0, len(mv)
    while i < n:
        key, i = _varint(mv, i)
        num, wt = key >> 3, key & 7
        if wt == 0:
            val, i = _varint(mv, i)
        elif wt == 2:
            ln, i = _varint(mv, i)
            if i + ln > n:
                raise ValueError("length-delimited field runs past the message")
            val, i = mv[i : i + ln], i + ln
        elif wt == 1:
            val, i = mv[i : i + 8], i + 8
        elif wt == 5:
            val, i = mv[i : i + 4], i + 4
        else:
            raise ValueError(f"unsupported wire type {wt}")
        if i > n:
            raise ValueError("field runs past the message")
        out.setdefault(num, []).append(val)
    return out


def _varint(mv: memoryview, i: int) -> tuple[int, int]:
    v = shift = 0
    while True:
        if i >= len(mv):
            raise ValueError("truncated varint")
        b = mv[i]
        i += 1
        v |= (b & 0x7F) << shift
        if not b & 0x80:
            return v, i
        shift += 7
        if shift > 63:
            raise ValueError("varint too long")


def _reals(vals: list, dtype: str) -> np.ndarray:
    """A repeated double/float field, packed (one blob) or not (one fixed-size value per entry)."""
    parts = [np.frombuffer(bytes(v), dtype=dtype) for v in vals]
    return np.concatenate(parts) if parts else np.zeros(0, dtype)


def _ints(vals: list) -> list[int]:
    out: list[int] = []
    for v in vals:
        if isinstance(v, int):
            out.append(v)
        else:  # packed varints
            i = 0
            while i < len(v):
                x, i = _varint(v, i)
                out.append(x)
    return out


def _one(fs: dict, num: int, default=None):
    return fs[num][-1] if num in fs else default


def _transform(buf) -> np.ndarray:
    t = _reals(pb_fields(buf).get(1, []), "<f8")
    if t.size != 16:
        raise ValueError(f"Transform with {t.size} values, not 16")
    return t.reshape(4, 4)


def _matrix_float(blob) -> np.ndarray:
    """A zlib-compressed serialised ``MatrixFloat`` -> array of its ``shape.dims``."""
    fs = pb_fields(zlib.decompress(bytes(blob)))
    data = _reals(fs.get(1, []), "<f4")
    dims = _ints(pb_fields(_one(fs, 2, b"")).get(1, [])) if 2 in fs else [data.size]
    if int(np.prod(dims)) != data.size:
        raise ValueError(f"MatrixFloat of {data.size} values does not match its shape {dims}")
    return data.reshape(dims)


@dataclass
class CameraCalib:
    K: np.ndarray  # (3, 3) pinhole
    dist: np.ndarray  # (5,) k1, k2, p1, p2, k3 (OpenCV order)
    extrinsic: np.ndarray  # (4, 4) camera (Waymo axes) -> vehicle
    width: int
    height: int


@dataclass
class LaserCalib:
    inclinations: np.ndarray | None  # (H,) ascending, or None for uniform in [min, max]
    inc_min: float
    inc_max: float
    extrinsic: np.ndarray  # (4, 4) laser -> vehicle


def parse_context(buf) -> tuple[str, dict[int, CameraCalib], dict[int, LaserCalib]]:
    fs = pb_fields(buf)
    name = bytes(_one(fs, 1, b"")).decode("utf-8", "replace")
    cams, lasers = {}, {}
    for c in fs.get(2, []):
        cf = pb_fields(c)
        intr = _reals(cf.get(2, []), "<f8")
        if intr.size < 4:
            raise ValueError("camera calibration without intrinsics")
        dist = np.zeros(5)
        dist[: min(5, intr.size - 4)] = intr[4:9]
        cams[int(_one(cf, 1, 0))] = CameraCalib(
            K_from(*intr[:4]), dist, _transform(_one(cf, 3, b"")), int(_one(cf, 4, 0)), int(_one(cf, 5, 0))
        )
    for c in fs.get(3, []):
        lf = pb_fields(c)
        inc = _reals(lf.get(2, []), "<f8")
        lo = _one(lf, 3)
        hi = _one(lf, 4)
        lasers[int(_one(lf, 1, 0))] = LaserCalib(
            inc if inc.size else None,
            float(np.frombuffer(bytes(lo), "<f8")[0]) if lo is not None else 0.0,
            float(np.frombuffer(bytes(hi), "<f8")[0]) if hi is not None else 0.0,
            _transform(_one(lf, 5, b"")),
        )
    return name, cams, lasers


@dataclass
class FrameHeader:
    timestamp: float
    pose: np.ndarray  # (4, 4) vehicle -> world
    images: dict[int, tuple[memoryview, np.ndarray | None, float | None]]  # camera -> (jpeg, pose, time)
    context: memoryview | None
    lasers: list = field(default_factory=list)  # raw Laser messages


def parse_frame(data: bytes) -> FrameHeader:
    fs = pb_fields(data)
    if 3 not in fs:
        raise ValueError("Frame without a vehicle pose")
    images = {}
    for im in fs.get(4, []):
        f = pb_fields(im)
        pose = _transform(f[3][-1]) if 3 in f else None
        t = float(np.frombuffer(bytes(f[5][-1]), "<f8")[0]) if 5 in f else None
        images[int(_one(f, 1, 0))] = (_one(f, 2, memoryview(b"")), pose, t)
    return FrameHeader(
        int(_one(fs, 2, 0)) * 1e-6, _transform(fs[3][-1]), images, _one(fs, 1), list(fs.get(5, []))
    )


# ------------------------------------------------------------------------------------------ geometry


def _rpy_to_R(rpy: np.ndarray) -> np.ndarray:
    """(..., 3) roll, pitch, yaw (3-2-1 Euler, as Waymo's range image poses) -> (..., 3, 3) Rz Ry Rx."""
    r, p, y = rpy[..., 0], rpy[..., 1], rpy[..., 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty(rpy.shape[:-1] + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def range_image_points(
    rng: np.ndarray, calib: LaserCalib, vehicle_pose: np.ndarray, pixel_pose: np.ndarray | None
) -> np.ndarray:
    """World points ``(N, 3)`` of the valid (range > 0) cells of range image ``rng (H, W)``.

    ``pixel_pose (H, W, 6)``: per-cell roll, pitch, yaw, x, y, z (vehicle -> world at the cell's capture
    time), else ``vehicle_pose (4, 4)`` for every cell."""
    H, W = rng.shape
    inc = calib.inclinations
    if inc is None or inc.size != H:
        inc = calib.inc_min + (np.arange(H) + 0.5) / H * (calib.inc_max - calib.inc_min)
    inc = np.asarray(inc, np.float64)[::-1]  # row 0 is the highest beam
    E = calib.extrinsic
    az = (1.0 - 2.0 * (np.arange(W) + 0.5) / W) * np.pi - np.arctan2(E[1, 0], E[0, 0])
    valid = rng > 0
    r = rng[valid].astype(np.float64)
    rows, cols = np.nonzero(valid)
    ci = np.cos(inc[rows])
    p = np.stack([r * ci * np.cos(az[cols]), r * ci * np.sin(az[cols]), r * np.sin(inc[rows])], -1)
    p = p @ E[:3, :3].T + E[:3, 3]  # vehicle frame
    if pixel_pose is not None:
        pp = pixel_pose[valid].astype(np.float64)
        return np.einsum("nij,nj->ni", _rpy_to_R(pp[:, :3]), p) + pp[:, 3:]
    return p @ vehicle_pose[:3, :3].T + vehicle_pose[:3, 3]


def lidar_points(header: FrameHeader, lasers: dict[int, LaserCalib]) -> np.ndarray:
    """World points ``(N, 3)`` of every laser's first return."""
    pts = []
    for las in header.lasers:
        lf = pb_fields(las)
        name = int(_one(lf, 1, 0))
        if name not in lasers or 2 not in lf:
            continue
        ri = pb_fields(lf[2][-1])
        if 2 not in ri:
            continue
        rng = _matrix_float(ri[2][-1])
        if rng.ndim != 3 or rng.shape[2] < 1:
            raise ValueError(f"laser {name}: range image of shape {rng.shape}")
        pix = _matrix_float(ri[4][-1]) if 4 in ri else None
        if pix is not None and pix.shape != rng.shape[:2] + (6,):
            raise ValueError(f"laser {name}: range image pose {pix.shape} does not match {rng.shape}")
        pts.append(range_image_points(rng[..., 0], lasers[name], header.pose, pix))
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def sparse_depth(
    points: np.ndarray, c2w: np.ndarray, K: np.ndarray, width: int, height: int, max_depth: float
) -> np.ndarray:
    """Depth ``(H, W)`` float32: the nearest of the world ``points (N, 3)`` that project to each pixel
    (rounded to the nearest pixel centre); 0 where none does."""
    R, t = c2w[:3, :3], c2w[:3, 3]
    X = (points - t) @ R  # R^T (p - t)
    z = X[:, 2]
    keep = (z > MIN_DEPTH) & (z <= max_depth)
    X, z = X[keep], z[keep]
    u = np.rint(K[0, 0] * X[:, 0] / z + K[0, 2]).astype(np.int64)
    v = np.rint(K[1, 1] * X[:, 1] / z + K[1, 2]).astype(np.int64)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    flat = np.full(height * width, np.inf)
    np.minimum.at(flat, v[inside] * width + u[inside], z[inside])
    flat[~np.isfinite(flat)] = 0.0
    return flat.reshape(height, width).astype(np.float32)


def camera_to_world(vehicle_pose: np.ndarray, extrinsic: np.ndarray) -> np.ndarray:
    """OpenCV-axes camera-to-world ``(4, 4)`` from vehicle-to-world and Waymo camera-to-vehicle."""
    A = np.eye(4)
    A[:3, :3] = CV_TO_WAYMO
    return vehicle_pose @ extrinsic @ A


# ------------------------------------------------------------------------------------------- frames


@dataclass
class WaymoFrameRef(FrameRef):
    offset: int = -1
    camera: int = 1
    calib: CameraCalib | None = None
    lasers: dict = field(default_factory=dict)


def segment_frames(path: Path, camera: int, verify_crc: bool) -> list[FrameRef]:
    """One :class:`WaymoFrameRef` per record of segment ``path`` holding an image of ``camera``; records
    that cannot be read become frames with a ``problem``."""
    frames: list[FrameRef] = []
    calib: CameraCalib | None = None
    lasers: dict = {}
    nan = np.full((4, 4), np.nan)
    n = 0  # records read
    try:
        for off, data in iter_records(path, verify_crc):
            fid = f"{n:04d}"
            n += 1
            try:
                h = parse_frame(data)
                if h.context is not None:
                    _, cams, las = parse_context(h.context)
                    calib = cams.get(camera, calib)
                    lasers = las or lasers
            except (ValueError, zlib.error) as exc:
                frames.append(FrameRef(fid, path, path, np.eye(3), nan, problem=f"unreadable Frame ({exc})"))
                continue
            if camera not in h.images:
                continue
            if calib is None:
                frames.append(
                    FrameRef(fid, path, path, np.eye(3), nan, problem="no calibration for the camera")
                )
                continue
            _, img_pose, t = h.images[camera]
            c2w = camera_to_world(img_pose if img_pose is not None else h.pose, calib.extrinsic)
            frames.append(
                WaymoFrameRef(
                    fid,
                    path,
                    path,
                    calib.K,
                    c2w,
                    t if t else h.timestamp,
                    DEPTH_SCALE,
                    offset=off,
                    camera=camera,
                    calib=calib,
                    lasers=lasers,
                )
            )
    except RecordError as exc:
        frames.append(
            FrameRef(f"{n:04d}+", path, path, np.eye(3), nan, problem=f"{exc}; the rest of the file is lost")
        )
    return frames


_MAPS: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def undistort_maps(calib: CameraCalib) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """cv2.remap maps ``(H, W)`` from the pinhole image to the distorted one, and the pixels with a source
    (cached per calibration: a job's frames share one camera)."""
    key = calib.K.tobytes() + calib.dist.tobytes() + struct.pack("<ii", calib.width, calib.height)
    if key not in _MAPS:
        if len(_MAPS) > 8:
            _MAPS.clear()
        size = (calib.width, calib.height)
        mx, my = cv2.initUndistortRectifyMap(calib.K, calib.dist, None, calib.K, size, cv2.CV_32FC1)
        ok = (mx >= -0.5) & (mx <= calib.width - 0.5) & (my >= -0.5) & (my <= calib.height - 0.5)
        _MAPS[key] = (mx, my, ok)
    return _MAPS[key]


def load_waymo_frame(
    f: FrameRef, max_depth: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Undistorted RGB, sparse LiDAR depth (metres, 0 = no point), pinhole K, mask (has a LiDAR point
    and an image source), 0 masked-invalid pixels (the absent points are not invalid values)."""
    if not isinstance(f, WaymoFrameRef) or f.calib is None:
        raise InputError(f"frame {f.frame_id}: not a Waymo frame reference")
    c = f.calib
    try:
        h = parse_frame(read_record(f.rgb, f.offset))
        jpeg = h.images[f.camera][0]
        pts = lidar_points(h, f.lasers)
    except (ValueError, zlib.error, KeyError) as exc:
        raise InputError(f"unreadable Frame record ({exc})") from None
    bgr = cv2.imdecode(np.frombuffer(bytes(jpeg), np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError("camera JPEG does not decode")
    if bgr.shape[:2] != (c.height, c.width):
        raise InputError(f"image {bgr.shape[1]}x{bgr.shape[0]} but calibration {c.width}x{c.height}")
    mx, my, ok = undistort_maps(c)
    rgb = cv2.remap(bgr, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    rgb = cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB)
    depth = sparse_depth(pts, f.pose, c.K, c.width, c.height, max_depth)
    depth[~ok] = 0.0
    return rgb, depth, c.K.copy(), depth > 0, 0


def segment_name(path: Path) -> str:
    s = path.stem
    s = s[len("segment-") :] if s.startswith("segment-") else s
    return s[: -len("_with_camera_labels")] if s.endswith("_with_camera_labels") else s


def find_segments(src: Path, split: str) -> list[Path]:
    if src.is_file():
        return [src]
    if split and (src / split).is_dir():
        return sorted((src / split).glob("*.tfrecord"))
    return sorted(src.glob("*.tfrecord"))


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    split = str(a["split"] or "")
    if split and split not in SPLITS:
        raise InputError(f"split={split!r}: expected one of {', '.join(SPLITS)}")
    if not src.exists():
        raise InputError(f"src={src} does not exist")
    if split and src.is_dir() and not (src / split).is_dir() and any((src / s).is_dir() for s in SPLITS):
        raise InputError(f"{src} has no {split}/ folder (found: {[s for s in SPLITS if (src / s).is_dir()]})")
    cams = [c.strip().upper() for c in str(a["cameras"]).split(",") if c.strip()]
    bad = [c for c in cams if c not in CAMERAS]
    if bad or not cams:
        raise InputError(f"cameras={a['cameras']!r}: expected names from {', '.join(CAMERAS)}")
    segments = find_segments(src, split)
    wanted = {s.strip() for s in str(a["scenes"] or "").split(",") if s.strip()}
    if wanted:
        segments = [p for p in segments if segment_name(p) in wanted or p.stem in wanted]
    if not segments:
        raise InputError(f"{src}: no Waymo segment (segment-*.tfrecord) for split {split or '(any)'}")
    jobs = [
        SceneJob(
            "waymo",
            f"{segment_name(p)}_{cam}",
            "driving",
            partial(segment_frames, p, CAMERAS[cam], bool(a["verify_crc"])),
            out,
            int(a["chunk"]),
            str(a["image_format"]),
            store_depth_scale=DEPTH_SCALE,
            loader=partial(load_waymo_frame, max_depth=float(a["max_depth"])),
        )
        for p in segments
        for cam in cams
    ]
    summary = run_conversion(jobs, out, int(a["workers"]), desc="Waymo segments x cameras", fit=a["fit"],
                             depth_format=a["depth_format"])
    summary["split"] = split or "all"
    summary["depth"] = "sparse LiDAR (first returns of all lasers), 0 + mask off where no point"
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    run_main(main)
