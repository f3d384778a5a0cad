"""Trajectory files: TUM, KITTI and EuRoC.

All poses are camera-to-world ``(N, 4, 4)`` float64 in metres. Timestamps are float64 seconds.

- TUM: ``timestamp tx ty tz qx qy qz qw`` per line, ``#`` comments (quaternion scalar-last).
- KITTI: 12 numbers per line, the row-major top 3×4 of the pose; no timestamps (``i * dt`` is used).
- EuRoC ground truth CSV: ``timestamp[ns], px, py, pz, qw, qx, qy, qz, ...`` (scalar-first).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from amb3r.errors import DataError, InputError
from amb3r.geometry.rotations import matrix_to_quaternion, quaternion_to_matrix
from amb3r.utils.files import atomic_write_text

TrajectoryFormat = str  # "tum" | "kitti" | "euroc"


def _rows(path: str | Path, delimiter: str | None = None) -> list[tuple[int, list[float]]]:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"trajectory file not found: {path}")
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = ""
    if "\x00" in text or (raw and not text):
        raise DataError(f"{path}: not a text trajectory file (binary content); give a TUM / KITTI / "
                        "EuRoC text file")
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split(delimiter) if delimiter else line.replace(",", " ").split()
        try:
            rows.append((lineno, [float(f) for f in fields]))
        except ValueError as exc:
            raise DataError(f"{path}:{lineno}: not a number in {line!r}") from exc
    return rows


def _poses_from_quat(
    xyz: np.ndarray, quat_xyzw: np.ndarray, where: str, invalid: str = "raise"
) -> np.ndarray:
    """``(N, 4, 4)`` poses; a row with a NaN / zero quaternion or a NaN position raises, or with
    ``invalid="nan"`` becomes an all-NaN pose (a converter then skips that one frame)."""
    norms = np.linalg.norm(quat_xyzw, axis=-1)
    bad = ~np.isfinite(norms) | (norms < 1e-8) | ~np.isfinite(xyz).all(-1)
    if bad.any() and invalid != "nan":
        rows = np.flatnonzero(bad)[:5].tolist()
        raise DataError(f"{where}: invalid pose at data row(s) {rows} (NaN or zero quaternion)")
    poses = np.tile(np.eye(4), (len(xyz), 1, 1))
    good = ~bad
    poses[good, :3, :3] = quaternion_to_matrix(quat_xyzw[good] / norms[good, None])
    poses[good, :3, 3] = xyz[good]
    poses[bad] = np.nan
    return poses


def _unique_stamps(path: str | Path, data: np.ndarray) -> np.ndarray:
    """Rows ``(N, 1 + k)`` led by a timestamp, returned unchanged (evo reads such files as they are, and
    results stay comparable), with a warning when one timestamp carries different poses: association
    then picks one of them, so the result depends on which."""
    if not np.isfinite(data[:, 0]).all():
        raise DataError(f"{path}: NaN or inf timestamp")
    stamps, counts = np.unique(data[:, 0], return_counts=True)
    if (counts == 1).all():
        return data
    conflicting = []
    for t in stamps[counts > 1]:
        rows = data[data[:, 0] == t]
        if not np.allclose(rows, rows[0]):
            conflicting.append(t)
    if conflicting:
        import logging

        msg = (f"{path}: {len(conflicting)} timestamp(s) carry different poses (first {conflicting[0]:.6f}); "
               "association picks one of them")
        logging.getLogger(__name__).warning(msg)
        print(f"warning: {msg}", file=sys.stderr, flush=True)
    return data


def read_tum(path: str | Path, invalid: str = "raise") -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory. Returns ``timestamps (N,)`` and camera-to-world ``poses (N, 4, 4)``.

    A row with a NaN / zero quaternion or a NaN position raises :class:`DataError`, or with
    ``invalid="nan"`` (the converters: they skip per frame) reads as an all-NaN pose."""
    rows = _rows(path)
    for lineno, r in rows:
        if len(r) != 8:
            raise DataError(f"{path}:{lineno}: TUM lines have 8 numbers, found {len(r)}")
    data = _unique_stamps(path, np.array([r for _, r in rows], dtype=np.float64).reshape(-1, 8))
    return data[:, 0], _poses_from_quat(data[:, 1:4], data[:, 4:8], str(path), invalid)


def read_kitti(path: str | Path, dt: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI pose file (3×4 row-major per line). Timestamps are ``i * dt``."""
    rows = _rows(path)
    for lineno, r in rows:
        if len(r) != 12:
            raise DataError(f"{path}:{lineno}: KITTI lines have 12 numbers, found {len(r)}")
    data = np.array([r for _, r in rows], dtype=np.float64).reshape(-1, 3, 4)
    if not np.isfinite(data).all():
        raise DataError(f"{path}: NaN or inf in poses")
    poses = np.tile(np.eye(4), (len(data), 1, 1))
    poses[:, :3, :] = data
    return np.arange(len(data), dtype=np.float64) * dt, poses


def read_euroc(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read an EuRoC ground-truth CSV (nanosecond stamps, scalar-first quaternions)."""
    rows = _rows(path)
    for lineno, r in rows:
        if len(r) < 8:
            raise DataError(f"{path}:{lineno}: EuRoC lines have at least 8 fields, found {len(r)}")
    data = _unique_stamps(path, np.array([r[:8] for _, r in rows], dtype=np.float64).reshape(-1, 8))
    quat_xyzw = data[:, [5, 6, 7, 4]]
    return data[:, 0] * 1e-9, _poses_from_quat(data[:, 1:4], quat_xyzw, str(path))


def read_trajectory(path: str | Path, fmt: TrajectoryFormat = "tum") -> tuple[np.ndarray, np.ndarray]:
    """Read a trajectory in ``fmt`` ("tum", "kitti" or "euroc")."""
    readers = {"tum": read_tum, "kitti": read_kitti, "euroc": read_euroc}
    if fmt not in readers:
        raise InputError(f"unknown trajectory format {fmt!r}; expected one of {sorted(readers)}")
    return readers[fmt](path)


def write_tum(path: str | Path, timestamps: np.ndarray, poses: np.ndarray) -> None:
    """Write camera-to-world ``poses (N, 4, 4)`` as TUM with 9+ significant digits, atomically."""
    timestamps = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (len(timestamps), 4, 4) and poses.shape != (len(timestamps), 3, 4):
        raise InputError(f"poses must be (N, 4, 4) or (N, 3, 4) with N={len(timestamps)}, got {poses.shape}")
    quat = matrix_to_quaternion(poses[:, :3, :3], normalize=True)  # (x, y, z, w)
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for ts, pose, q in zip(timestamps, poses, quat):
        t = pose[:3, 3]
        lines.append(" ".join([f"{ts:.6f}"] + [f"{v:.10g}" for v in (*t, *q)]))
    atomic_write_text(path, "\n".join(lines) + "\n")


def write_kitti(path: str | Path, poses: np.ndarray) -> None:
    """Write camera-to-world ``poses (N, 4, 4)`` in the KITTI 3×4 row-major format, atomically."""
    poses = np.asarray(poses, dtype=np.float64)
    lines = [" ".join(f"{v:.10g}" for v in p[:3, :4].reshape(-1)) for p in poses]
    atomic_write_text(path, "\n".join(lines) + "\n")
