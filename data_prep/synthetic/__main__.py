"""``python -m data_prep.synthetic mode=sequence|shards out=DIR key=value ...``: procedural scenes.

``mode=sequence`` writes one TUM RGB-D layout folder (rgb/, depth/, rgb.txt, depth.txt, groundtruth.txt,
calibration.txt, synthetic.json) of ``frames`` frames along ``trajectory``; ``mode=shards`` writes training
shards of ``scenes`` scenes (``chunk`` frames per sample, ``scenes_per_shard`` per shard family, RGB as
``image_format``, scene ``k`` of type ``scene_types[k % len(scene_types)]``; see docs/data_format.md).
``out`` must be new, empty, or made by an earlier run with the same settings (that run is resumed); other
data is never overwritten."""

from __future__ import annotations

import json
from pathlib import Path

from amb3r.cli.settings import validate
from amb3r.errors import InputError
from amb3r.utils.files import atomic_write_json

from ..cli import parse_args, run_main
from ..common import fit_resolutions
from .generate import build_sequence, write_sequence
from .render import SCENE_TYPES
from .shards_job import write_synthetic_shards

DEFAULTS = {
    "mode": "sequence",
    "out": None,
    "trajectory": "walk",
    "frames": 100,
    "seed": 0,
    "width": 224,
    "height": 168,
    "scene": None,
    "stride": 1,
    "fx": None,
    "workers": 0,
    # shards mode
    "scenes": 8,
    "chunk": 64,
    "scenes_per_shard": 8,
    "image_format": "jpg",
    "shard_samples": 0,  # > 0: a new shard every that many chunks (a scene spans shards)
    "scene_types": list(SCENE_TYPES),  # the types scene k cycles through: scene_types[k % len]
    "fit": None,  # paper or [[W, H], ...]: frames stored at the largest size these buckets read
    "depth_format": "png16",  # or npy16: faster to decode, ~2x larger
}


# what makes the data: re-running into a folder made with other values would mix two datasets
_MAKES = {"sequence": ("trajectory", "frames", "seed", "width", "height", "scene", "stride", "fx"),
          "shards": ("frames", "seed", "width", "height", "chunk", "scenes_per_shard", "image_format",
                      "shard_samples", "scene_types", "fit", "depth_format")}
SETTINGS_FILE = "generator.json"


def _claim(out: Path, a: dict) -> None:
    """Refuse to write into a folder holding other data: a dataset not made by this tool, or one made
    with other settings (a re-run with the same settings resumes / rewrites the same files)."""
    mine = {"mode": a["mode"], **{k: a[k] for k in _MAKES[a["mode"]]}}
    record = out / SETTINGS_FILE
    if record.is_file():
        try:
            theirs = json.loads(record.read_text())
        except (OSError, ValueError):
            theirs = None
        if isinstance(theirs, dict) and a["mode"] == "shards":
            theirs.setdefault("scene_types", list(SCENE_TYPES))  # records from before the settings
            theirs.setdefault("fit", None)
            theirs.setdefault("depth_format", "png16")
        if theirs != mine:
            diff = sorted(k for k in set(mine) | set(theirs or {}) if (theirs or {}).get(k) != mine.get(k))
            raise InputError(
                f"{out} holds data generated with other settings ({', '.join(diff) or 'unreadable record'} "
                f"differ: {({k: (theirs or {}).get(k) for k in diff})}); pick another out= or delete it"
            )
        return
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out} already exists and holds other data; pick an empty or new out= folder "
                         "(the generator never overwrites a dataset it did not make)")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(record, mine)


def main(argv: list[str]) -> dict:
    a = parse_args(argv, DEFAULTS, required=("out",))
    if isinstance(a["scene_types"], str):  # scene_types=object or scene_types=object,indoor
        a["scene_types"] = [t.strip() for t in a["scene_types"].split(",") if t.strip()]
    validate("data_prep.synthetic", a)
    _claim(Path(str(a["out"])), a)
    if a["mode"] == "sequence":
        spec = build_sequence(
            str(a["trajectory"]),
            int(a["frames"]),
            int(a["seed"]),
            int(a["width"]),
            int(a["height"]),
            a["scene"],
            int(a["stride"]),
            a["fx"],
        )
        summary = write_sequence(spec, a["out"], int(a["workers"]))
    elif a["mode"] == "shards":
        summary = write_synthetic_shards(
            a["out"],
            int(a["scenes"]),
            int(a["seed"]),
            int(a["frames"]),
            int(a["width"]),
            int(a["height"]),
            int(a["chunk"]),
            int(a["scenes_per_shard"]),
            int(a["workers"]),
            str(a["image_format"]),
            int(a["shard_samples"]),
            [str(t) for t in a["scene_types"]],
            fit=fit_resolutions(a["fit"]),
            depth_format=str(a["depth_format"]),
        )
    else:
        raise InputError(f"mode must be sequence or shards, got {a['mode']!r}")
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    run_main(main)
