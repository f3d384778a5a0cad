"""WildRGB-D (Xia et al. CVPR 2024) -> shards.
``python -m data_prep.wildrgbd src=DIR out=DIR [split=train|val scenes= stride=1 chunk=64 workers=0
image_format=jpg]``

Layout (as downloaded, one archive per category): ``src/<category>/scenes/scene_NNN/`` with
``rgb/NNNNN.png``, ``depth/NNNNN.png`` (16-bit millimetres, 0 = no depth), ``masks/NNNNN.png`` (the
object's mask; not used: the depth of the whole view is kept), ``metadata`` (JSON without extension:
``K`` the 3x3 intrinsics flattened column by column, ``w``, ``h``) and ``cam_poses.txt`` (one line per
frame: the frame index, then the 4x4 camera-to-world matrix row by row, OpenCV axes, metres). Each
category holds the official lists ``nvs_list.json`` and ``camera_eval_list.json`` (``{"train": [...],
"val": [...]}`` of ``scenes/scene_NNN``). ``src`` may also be one category folder.

- ``split=train``: scenes in the train list of every list file present; ``split=val``: the other listed
  scenes (as public WildRGB-D preprocessing defines its test set); no ``split``: every scene on disk.
  Scenes outside the chosen split are counted in the summary's ``split``.
- Scene name ``<category>_scene_NNN``; scene type ``object``; metric; depth stored as 16-bit PNG, mm.
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import numpy as np

from amb3r.errors import InputError

from .cli import parse_args, run_main
from .common import FrameRef, SceneJob, run_conversion, select_scenes

DEFAULTS = {
    "src": None,
    "out": None,
    "split": "",
    "scenes": "",
    "stride": 1,
    "chunk": 64,
    "workers": 0,
    "image_format": "jpg",
    "fit": None,  # paper or [[W, H], ...]: frames stored for these training buckets
    "depth_format": None,  # png16 | npy16 (faster to decode, ~2x larger); None: the converter\'s
}
SPLITS = ("train", "val")
LIST_FILES = ("nvs_list.json", "camera_eval_list.json")


def read_intrinsics(scene: Path) -> np.ndarray:
    meta = json.loads((scene / "metadata").read_text())
    K = np.asarray(meta["K"], dtype=np.float64).reshape(3, 3).T  # stored column by column
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{scene / 'metadata'}: K {K.tolist()} is not a pinhole")
    return K


def read_cam_poses(path: Path) -> dict[int, np.ndarray]:
    """``cam_poses.txt`` -> {frame index: camera-to-world (4, 4)}; a malformed line gives a NaN pose."""
    poses = {}
    for ln in path.read_text().splitlines():
        f = ln.split()
        if not f:
            continue
        try:
            k = int(float(f[0]))
        except ValueError:
            continue
        vals = np.full(16, np.nan)
        try:
            if len(f) == 17:
                vals = np.array([float(x) for x in f[1:]])
        except ValueError:
            pass
        poses[k] = vals.reshape(4, 4)
    return poses


def scene_frames(scene: Path, stride: int) -> list[FrameRef]:
    K = read_intrinsics(scene)
    poses = read_cam_poses(scene / "cam_poses.txt")
    frames = []
    for k in sorted(poses)[::stride]:
        name = f"{k:05d}"
        frames.append(
            FrameRef(name, scene / "rgb" / f"{name}.png", scene / "depth" / f"{name}.png", K, poses[k])
        )
    return frames


def read_split_lists(category: Path) -> tuple[set[str], set[str]] | None:
    """(train, val) scene names (``scene_NNN``) of one category, or None without list files."""
    lists = []
    for name in LIST_FILES:
        p = category / name
        if p.is_file():
            try:
                data = json.loads(p.read_text())
                lists.append({s: {Path(x).name for x in data.get(s, [])} for s in SPLITS})
            except (ValueError, AttributeError) as exc:
                raise InputError(f"{p}: not a WildRGB-D split list ({exc})") from None
    if not lists:
        return None
    train = set.intersection(*(ls["train"] for ls in lists))
    listed = set.union(*(ls["train"] | ls["val"] for ls in lists))
    return train, listed - train


def find_categories(src: Path) -> list[Path]:
    if (src / "scenes").is_dir():
        return [src]
    return sorted(p for p in src.iterdir() if (p / "scenes").is_dir())


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("src", "out"))
    src, out = Path(a["src"]), Path(a["out"])
    split = str(a["split"] or "")
    if split and split not in SPLITS:
        raise InputError(f"split={split!r}: expected one of {', '.join(SPLITS)} (or leave it out for all)")
    if not src.is_dir():
        raise InputError(f"src={src} is not a folder")
    cats = find_categories(src)
    if not cats:
        raise InputError(f"{src}: no WildRGB-D category (<category>/scenes/scene_NNN)")
    scenes: dict[str, Path] = {}
    skipped: dict[str, int] = {}
    for cat in cats:
        lists = read_split_lists(cat) if split else None
        if split and lists is None:
            raise InputError(
                f"split={split} needs {cat}/{LIST_FILES[0]} or {LIST_FILES[1]} (WildRGB-D's lists)"
            )
        for sc in sorted(p for p in (cat / "scenes").iterdir() if (p / "cam_poses.txt").is_file()):
            if lists is not None:
                train, val = lists
                where = "train" if sc.name in train else "val" if sc.name in val else None
                if where != split:
                    reason = f"in split {where}" if where else "not in the split lists"
                    skipped[reason] = skipped.get(reason, 0) + 1
                    continue
            scenes[f"{cat.name}_{sc.name}"] = sc
    names = select_scenes(list(scenes), a["scenes"])
    if not names:
        raise InputError(f"{src}: no WildRGB-D scene in split {split}; skipped {skipped}")
    jobs = [
        SceneJob(
            "wildrgbd",
            n,
            "object",
            partial(scene_frames, scenes[n], int(a["stride"])),
            out,
            int(a["chunk"]),
            str(a["image_format"]),
        )
        for n in names
    ]
    summary = run_conversion(jobs, out, int(a["workers"]), desc="WildRGB-D scenes", fit=a["fit"],
                             depth_format=a["depth_format"])
    summary["split"] = {
        "partition": split or "all",
        "scenes_skipped": sum(skipped.values()),
        "by_reason": skipped,
    }
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    run_main(main)
