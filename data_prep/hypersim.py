"""Hypersim (apple/ml-hypersim) -> shards.
``python -m data_prep.hypersim src=DIR out=DIR [camera_params=CSV split=train|val|test split_csv=CSV
stride=1 chunk=64 workers=0 image_format=jpg]``

Layout (as downloaded, one folder per scene ``ai_VVV_NNN``; ``src`` may be one scene or a folder of them):
``images/scene_cam_NN_final_hdf5/frame.IIII.color.hdf5`` (linear HDR RGB ``(H, W, 3)``),
``images/scene_cam_NN_geometry_hdf5/frame.IIII.depth_meters.hdf5`` (Euclidean distance to the camera
centre in metres, NaN where no geometry) and, optionally, ``frame.IIII.render_entity_id.hdf5`` (-1 = no
geometry), ``_detail/cam_NN/camera_keyframe_{positions,orientations}.hdf5`` (``(N, 3)`` camera centres in
asset units, ``(N, 3, 3)`` world-from-camera rotations with x right, y up, z backwards; row ``IIII`` is
frame ``IIII``) and ``_detail/metadata_scene.csv`` (``meters_per_asset_unit``). Every dataset is named
``dataset`` inside its HDF5 file. One shard job per (scene, camera trajectory); scene type ``indoor``.

Conversion:
- colour: ml-hypersim's tone mapping (``scene_generate_images_tonemap.py``): scale so that the 90th
  percentile of the brightness ``0.3 R + 0.59 G + 0.11 B`` over valid pixels becomes 0.8 after gamma
  1/2.2, then ``clip((scale * rgb) ** (1/2.2), 0, 1)``. Valid pixels: render_entity_id != -1, or finite
  distance where that file is absent.
- intrinsics: from the scene's ``M_cam_from_uv`` (``metadata_camera_parameters.csv`` of
  ml-hypersim/contrib/mikeroberts3000, ``camera_params=``; ``src/metadata_camera_parameters.csv`` is
  used when present). It maps ``(u, v, 1)`` (u, v in [-1, 1] from the left/bottom image edge to the
  right/top edge; pixel centres at ``u = -1 + (2 i + 1) / W``, ``v = 1 - (2 j + 1) / H``) to a camera ray.
  Pixels are a projective function of the ray, ``p ~ P d`` with ``P (3, 3)``; the RQ decomposition
  ``P = K R`` gives a pinhole ``K`` and a rotation ``R`` of the camera frame, exact for Hypersim's
  tilt-shift scenes too. A scene is refused (reported, not converted) when ``K`` has skew or its
  principal point lies within 1/5 of the image side from a border (the loader's crop needs a centred
  principal point). Without the CSV every scene is assumed to be the standard camera: a pinhole with a
  60° horizontal field of view and the principal point at the image centre (``fx = fy = W / (2 tan
  30°)``), which is right for about 40 % of the scenes only.
- depth: planar ``z = distance / |K^-1 (i, j, 1)|`` along the (rotated) optical axis.
- pose: camera-to-world in OpenCV axes, ``R_world_from_cam diag(1, -1, -1) R^T``, centre
  ``position * meters_per_asset_unit``.
- split: ml-hypersim's ``metadata_images_split_scene_v1.csv`` (columns ``scene_name, camera_name,
  frame_id, included_in_public_release, exclude_reason, split_partition_name``; ``split_csv=``, or found
  at ``src/``). When it is there, frames it excludes from the public release (or does not list) are
  skipped; with ``split=`` only that partition's frames are converted. The summary's ``split`` counts
  the frames skipped, by reason. ``stride`` then thins the kept frames.
"""

from __future__ import annotations

import csv
import json
import logging
import re
from functools import partial
from pathlib import Path

import numpy as np

from amb3r.errors import InputError

from .cli import parse_args, run_main
from .common import FrameRef, SceneJob, ray_norms, run_conversion

log = logging.getLogger(__name__)

DEFAULTS = {
    "src": None,
    "out": None,
    "camera_params": "",
    "split": "",
    "split_csv": "",
    "stride": 1,
    "chunk": 64,
    "workers": 0,
    "image_format": "jpg",
    "fit": None,  # paper or [[W, H], ...]: frames stored for these training buckets
    "depth_format": None,  # png16 | npy16 (faster to decode, ~2x larger); None: the converter\'s
}

GAMMA = 1.0 / 2.2  # ml-hypersim tone mapping: gamma, percentile, target brightness, epsilon
PERCENTILE = 90
BRIGHTNESS_TARGET = 0.8
BRIGHTNESS_EPS = 1e-4
SPLITS = ("train", "val", "test")
SPLIT_CSV = "metadata_images_split_scene_v1.csv"
STANDARD_HFOV = np.pi / 3  # the standard Hypersim camera: 60° horizontal field of view
GL_TO_CV = np.diag([1.0, -1.0, -1.0])  # Hypersim camera axes (x right, y up, z back) -> OpenCV


def _h5(path: Path) -> np.ndarray:
    import h5py  # optional dependency (extra "hypersim")

    with h5py.File(path, "r") as f:
        return f["dataset"][()]


def standard_M_cam_from_uv(width: int, height: int) -> np.ndarray:
    """``M_cam_from_uv (3, 3)`` of the standard camera (60° horizontal FOV, square pixels, no shift)."""
    t = np.tan(STANDARD_HFOV / 2)
    return np.diag([t, t * height / width, -1.0])


def pinhole_from_M(M: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The pinhole equivalent of Hypersim's ray model ``d_gl = M (u, v, 1)``.

    Returns ``K (3, 3)`` in pixels (OpenCV, pixel centres at integers) and ``R (3, 3)`` with
    ``p ~ K R d_cv`` for an OpenCV-axes ray ``d_cv``; ``R = I`` for cameras without tilt.
    Raises InputError when ``M`` is singular or the camera is not a skew-free pinhole.
    """
    from scipy.linalg import rq

    M = np.asarray(M, dtype=np.float64)
    if M.shape != (3, 3) or not np.isfinite(M).all() or abs(np.linalg.det(M)) < 1e-12:
        raise InputError(f"M_cam_from_uv {M.tolist()} is not an invertible 3x3 matrix")
    # pixel (i, j, 1) = A (u, v, 1): u in [-1, 1] spans the width, v in [-1, 1] runs bottom to top
    A = np.array([[width / 2, 0, width / 2 - 0.5], [0, -height / 2, height / 2 - 0.5], [0, 0, 1]])
    P = A @ np.linalg.inv(M) @ GL_TO_CV
    K, R = rq(P)
    D = np.diag(np.sign(np.diag(K)))
    K, R = K @ D, D @ R
    K = K / K[2, 2]
    centre_ray = GL_TO_CV @ M @ np.array([0.0, 0.0, 1.0])
    if np.linalg.det(R) < 0 or (R @ centre_ray)[2] <= 0:
        raise InputError(
            f"M_cam_from_uv {M.round(6).tolist()} does not look forward (-z); not a Hypersim camera"
        )
    if abs(K[0, 1]) > 1e-2:
        raise InputError(
            f"camera is not a plain pinhole: its tilt-shift gives a skew of {K[0, 1]:.2f} px, which the "
            "shard intrinsics (fx, fy, cx, cy) cannot hold"
        )
    K[0, 1] = 0.0
    cx, cy = K[0, 2], K[1, 2]
    if min(cx + 0.5, width - 0.5 - cx) < width / 5 or min(cy + 0.5, height - 0.5 - cy) < height / 5:
        raise InputError(
            f"tilt-shift puts the principal point at ({cx:.1f}, {cy:.1f}) in a {width}x{height} image, "
            "too close to the border for the loader's centred crop"
        )
    return K, R


def tonemap(rgb: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """ml-hypersim's tone mapping of linear HDR ``rgb (H, W, 3)`` -> uint8 ``(H, W, 3)``.

    ``valid (H, W)`` bool: the pixels whose brightness sets the exposure (not the empty background).
    """
    rgb = np.nan_to_num(np.asarray(rgb, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    scale = 1.0
    if valid.any():
        brightness = 0.3 * rgb[..., 0] + 0.59 * rgb[..., 1] + 0.11 * rgb[..., 2]
        p = float(np.percentile(brightness[valid], PERCENTILE))
        scale = 0.0 if p < BRIGHTNESS_EPS else BRIGHTNESS_TARGET ** (1.0 / GAMMA) / p
    ldr = np.clip(np.power(np.maximum(scale * rgb, 0.0), GAMMA), 0.0, 1.0)
    return np.round(ldr * 255.0).astype(np.uint8)


def read_camera_params(path: Path) -> dict[str, dict[str, str]]:
    """``metadata_camera_parameters.csv`` -> {scene_name: row}."""
    with open(path, newline="") as fh:
        return {r["scene_name"]: r for r in csv.DictReader(fh)}


def read_split_csv(path: Path) -> dict[tuple[str, str], dict[int, tuple[bool, str, str]]]:
    """``metadata_images_split_scene_v1.csv`` -> {(scene, camera): {frame_id: (included in the public
    release, exclude reason, partition)}}."""
    out: dict[tuple[str, str], dict[int, tuple[bool, str, str]]] = {}
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        need = {"scene_name", "camera_name", "frame_id", "included_in_public_release", "split_partition_name"}
        if not need <= set(reader.fieldnames or ()):
            raise InputError(f"{path}: not ml-hypersim's split CSV (needs columns {sorted(need)})")
        for r in reader:
            included = r["included_in_public_release"].strip().lower() in ("true", "1", "yes")
            reason = (r.get("exclude_reason") or "").strip()
            cam = out.setdefault((r["scene_name"].strip(), r["camera_name"].strip()), {})
            cam[int(float(r["frame_id"]))] = (included, reason, r["split_partition_name"].strip())
    return out


def split_frames(
    listed: dict[int, tuple[bool, str, str]] | None, ids: list[int], split: str, counts: dict[str, int]
) -> list[int]:
    """The frame ids of ``ids`` that the split CSV keeps (in the public release, and in partition
    ``split`` unless it is empty); the others are counted in ``counts`` by reason."""
    keep = []
    for k in ids:
        row = None if listed is None else listed.get(k)
        if row is None:
            reason = "not listed in the split CSV"
        elif not row[0]:
            reason = f"excluded ({row[1] or 'no reason given'})"
        elif split and row[2] != split:
            reason = f"in split {row[2] or '(none)'}"
        else:
            keep.append(k)
            continue
        counts[reason] = counts.get(reason, 0) + 1
    return keep


def frame_ids_on_disk(scene: Path, cam: str) -> list[int]:
    img = scene / "images"
    paths = list((img / f"scene_{cam}_final_hdf5").glob("frame.*.color.hdf5"))
    paths += (img / f"scene_{cam}_geometry_hdf5").glob("frame.*.depth_meters.hdf5")
    return sorted({_frame_index(p) for p in paths})


def _M_from_row(row: dict[str, str]) -> np.ndarray:
    return np.array([[float(row[f"M_cam_from_uv_{a}{b}"]) for b in range(3)] for a in range(3)])


def meters_per_asset_unit(scene: Path, row: dict[str, str] | None) -> float:
    p = scene / "_detail" / "metadata_scene.csv"
    if p.is_file():
        with open(p, newline="") as fh:
            for r in csv.DictReader(fh):
                if r.get("parameter_name") == "meters_per_asset_unit":
                    return float(r["parameter_value"])
    if row is not None and row.get("settings_units_info_meters_scale"):
        return float(row["settings_units_info_meters_scale"])
    raise InputError(f"{p}: missing (or without meters_per_asset_unit); cannot scale {scene.name} to metres")


def camera_frames(
    scene: Path, cam: str, row: dict[str, str] | None, stride: int, keep: list[int] | None = None
) -> list[FrameRef]:
    """The frames of trajectory ``cam`` of ``scene`` with K and OpenCV camera-to-world poses in metres;
    only frames ``keep`` (all when None), then every ``stride``-th.

    Image size comes from the first colour file; a refused camera model raises InputError."""
    img = scene / "images"
    colors = sorted((img / f"scene_{cam}_final_hdf5").glob("frame.*.color.hdf5"))
    depths = sorted((img / f"scene_{cam}_geometry_hdf5").glob("frame.*.depth_meters.hdf5"))
    ids = sorted({_frame_index(p) for p in colors + depths})
    if keep is not None:
        kept = set(keep)
        ids = [k for k in ids if k in kept]
    ids = ids[::stride]
    if not ids:
        return []
    shape_src = colors[0] if colors else depths[0]
    h, w = _h5(shape_src).shape[:2]
    M = _M_from_row(row) if row is not None else standard_M_cam_from_uv(w, h)
    try:
        K, R_tilt = pinhole_from_M(M, w, h)
    except InputError as exc:
        raise InputError(f"hypersim scene {scene.name}: {exc}; scene not converted") from None
    mpau = meters_per_asset_unit(scene, row)
    det = scene / "_detail" / cam
    positions = _h5(det / "camera_keyframe_positions.hdf5").astype(np.float64)
    orientations = _h5(det / "camera_keyframe_orientations.hdf5").astype(np.float64)
    frames = []
    for k in ids:
        pose = np.full((4, 4), np.nan)
        if k < len(positions) and k < len(orientations):
            pose = np.eye(4)
            pose[:3, :3] = orientations[k] @ GL_TO_CV @ R_tilt.T
            pose[:3, 3] = positions[k] * mpau
        name = f"frame.{k:04d}"
        entity = img / f"scene_{cam}_geometry_hdf5" / f"{name}.render_entity_id.hdf5"
        frames.append(
            FrameRef(
                name,
                img / f"scene_{cam}_final_hdf5" / f"{name}.color.hdf5",
                img / f"scene_{cam}_geometry_hdf5" / f"{name}.depth_meters.hdf5",
                K,
                pose,
                mask=entity if entity.is_file() else None,
            )
        )
    return frames


def _frame_index(p: Path) -> int:
    m = re.match(r"frame\.(\d+)\.", p.name)
    return int(m.group(1)) if m else -1


def load_hypersim_frame(f: FrameRef) -> tuple[np.ndarray, np.ndarray, np.ndarray, None, int]:
    """Tone-mapped RGB, planar depth (metres, invalid -> 0), K, no mask, number of depth pixels masked."""
    color = _h5(f.rgb)
    dist = _h5(f.depth).astype(np.float64)
    if color.ndim != 3 or color.shape[2] < 3 or color.shape[:2] != dist.shape:
        raise InputError(f"{f.rgb}: colour {color.shape} and distance {dist.shape} do not match")
    bad = ~np.isfinite(dist) | (dist < 0)
    valid = ~bad
    if f.mask is not None:
        entity = _h5(f.mask)
        if entity.shape == dist.shape:
            valid = entity != -1
    rgb = tonemap(color[..., :3], valid)
    h, w = dist.shape
    depth = np.where(bad, 0.0, dist / ray_norms(f.K, w, h)).astype(np.float32)
    return rgb, depth, np.asarray(f.K, dtype=np.float64), None, int(bad.sum())


def find_scenes(src: Path) -> list[Path]:
    """Scene folders (with ``_detail/`` and ``images/``): ``src`` itself or its children."""
    if (src / "_detail").is_dir() and (src / "images").is_dir():
        return [src]
    return sorted(p for p in src.iterdir() if (p / "_detail").is_dir() and (p / "images").is_dir())


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    try:
        import h5py  # noqa: F401
    except ImportError:
        raise InputError("the Hypersim converter reads HDF5: pip install 'amb3r[hypersim]'") from None
    if not src.is_dir():
        raise InputError(f"src={src} is not a folder")
    scenes = find_scenes(src)
    if not scenes:
        raise InputError(f"{src}: no Hypersim scene (ai_VVV_NNN/_detail and ai_VVV_NNN/images)")
    params_path = Path(a["camera_params"]) if a["camera_params"] else src / "metadata_camera_parameters.csv"
    if a["camera_params"] and not params_path.is_file():
        raise InputError(
            f"camera_params={params_path} does not exist (ml-hypersim's metadata_camera_parameters.csv)"
        )
    params = read_camera_params(params_path) if params_path.is_file() else None
    if params is None:
        log.warning(
            "no metadata_camera_parameters.csv: assuming the standard 60° pinhole for every scene "
            "(wrong for tilt-shift scenes; pass camera_params=...)"
        )
    split = str(a["split"] or "")
    if split and split not in SPLITS:
        raise InputError(f"split={split!r}: expected one of {', '.join(SPLITS)} (or leave it out for all)")
    split_path = Path(a["split_csv"]) if a["split_csv"] else src / SPLIT_CSV
    if a["split_csv"] and not split_path.is_file():
        raise InputError(f"split_csv={split_path} does not exist (ml-hypersim's {SPLIT_CSV})")
    split_rows = read_split_csv(split_path) if split_path.is_file() else None
    if split and split_rows is None:
        raise InputError(f"split={split} needs ml-hypersim's {SPLIT_CSV}: pass split_csv=, or put it in src/")
    skipped_by_split: dict[str, int] = {}
    jobs, refused = [], []
    for s in scenes:
        if params is not None and s.name not in params:
            refused.append(f"{s.name}: not in {params_path}; scene not converted")
            continue
        row = params[s.name] if params is not None else None
        for cam_dir in sorted((s / "_detail").glob("cam_*")):
            if not (s / "images" / f"scene_{cam_dir.name}_final_hdf5").is_dir():
                continue
            keep = None
            if split_rows is not None:
                listed = split_rows.get((s.name, cam_dir.name))
                keep = split_frames(listed, frame_ids_on_disk(s, cam_dir.name), split, skipped_by_split)
                if not keep:
                    continue
            jobs.append(
                SceneJob(
                    "hypersim",
                    f"{s.name}_{cam_dir.name}",
                    "indoor",
                    partial(camera_frames, s, cam_dir.name, row, int(a["stride"]), keep),
                    out,
                    int(a["chunk"]),
                    str(a["image_format"]),
                    store_depth_scale=1000.0,
                    loader=load_hypersim_frame,
                )
            )
    if not jobs:
        why = "; ".join(refused + [f"{n} frames {r}" for r, n in skipped_by_split.items()])
        raise InputError(f"{src}: no Hypersim camera trajectory to convert; {why}")
    summary = run_conversion(jobs, out, workers=int(a["workers"]), desc="Hypersim trajectories", fit=a["fit"],
                             depth_format=a["depth_format"])
    summary["camera_model"] = (
        str(params_path) if params is not None else "standard 60° pinhole (no camera_params)"
    )
    summary["split"] = {
        "csv": str(split_path) if split_rows is not None else None,
        "partition": split or "all",
        "frames_skipped": sum(skipped_by_split.values()),
        "by_reason": skipped_by_split,
    }
    summary["scenes_failed"] += [{"error": m} for m in refused]
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    run_main(main)
