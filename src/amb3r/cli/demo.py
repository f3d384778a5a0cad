"""The embedded demo (``make demo``; ``python -m amb3r.cli.demo [--out DIR] [--scale F]``).

On a CPU with no downloads: generate procedural synthetic shards, train the tiny front-end
(``task=frontend``), freeze it and train the tiny back-end (``task=backend``), train the metric scale head
(``task=scale_head``), then evaluate on held-out synthetic scenes and print front-end alone vs with the
back-end: depth abs-rel and δ<1.25 (one median scale per sequence), point-map error after the median
scale, and the metric-scale error ``|median(d_metric / d_gt) - 1|``. Writes ``<out>/results.json`` with the
rows ``frontend`` and ``backend`` (numbers measured by this run), the back-end's relative change with a 95 %
paired scene-bootstrap interval over all held-out scenes and within each scene type
(``change_vs_frontend``), and the stages' summaries.

Every stage is an ``amb3r-train experiment=demo task=...`` run (see ``conf/experiment/demo.yaml``), so the
demo exercises exactly what users run. The back-end stage trains on scenes the front-end never saw
(``--backend-scenes``, another seed): behind a front-end that has fitted its own training scenes there is
nothing left to correct, while on fresh scenes the front-end makes the errors it makes on held-out ones.
``--scale`` multiplies the number of training samples per stage (1.0: the 15-minute budget on 2 cores; the
tests use a small fraction).

Scene types: the front-end trains on all four (rooms, turntables, streets, open scenes), the back-end
stage and the held-out scenes are object-centric turntables by default (``--scene-types``), the scene type
where the ablation study finds the back-end's gain; on the four-type mix (``--scene-types
indoor,object,driving,outdoor``) the back-end's overall change is nil at this size (docs/ablations.md
H7-H9, README).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from amb3r.cli._common import fail
from amb3r.utils.files import atomic_write_json

ROWS = ("frontend", "backend")
COLUMNS = ("abs_rel", "delta_1_25", "pointmap_err", "metric_scale_err", "auc_30")

# samples per epoch and epochs of each stage at --scale 1 (batch 2 of 3-4 frames at 56 x 42)
STAGES: dict[str, dict[str, Any]] = {
    "frontend": {"samples": 200, "epochs": 14, "lr": 1.0e-3},
    # the back-end trains on scenes the front-end was not trained on (on its own training scenes the
    # front-end is overfitted, train loss 2.1 vs 2.66 held out, and leaves nothing to correct), lr 3e-3, no
    # weight decay on the zero convs, raw prediction supervised (with ROE alignment it did no better end to
    # end). On the four-type mix its gain on 32 held-out scenes is within noise (the training issue's note);
    # on object-centric scenes (the default) it is not (README)
    "backend": {
        "samples": 200,
        "epochs": 8,
        "lr": 3.0e-3,
        "fresh_scenes": True,
        "overrides": ["task.loss.scale_align=false", "task.optimizer.weight_decay=0.0"],
    },
    "scale_head": {"samples": 200, "epochs": 3, "lr": 1.0e-3},
}


# all scene types (= amb3r.data.shards.SCENE_TYPES, not imported here: cv2 would load for --help); the
# demo's defaults for the front-end's training scenes, and for the back-end's and the held-out ones
SCENE_TYPES = ("indoor", "object", "driving", "outdoor")
FRONTEND_SCENE_TYPES = SCENE_TYPES
# object-centric (turntable) scenes: where the ablation study finds the back-end's gain (docs/ablations.md
# H7-H9; on the four-type mix it is none at this size, README)
BACKEND_SCENE_TYPES = ("object",)


def _run(cmd: list[str], log_path: Path, env: dict[str, str]) -> None:
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("w") as log:
        proc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, check=False)
    if proc.returncode != 0:
        tail = log_path.read_text()[-4000:]
        raise SystemExit(f"demo: `{' '.join(cmd)}` failed (exit {proc.returncode}); log {log_path}:\n{tail}")


def make_shards(data_dir: Path, splits: list[tuple[str, int, int]], env: dict[str, str],
                frames: int = 24, scene_types: dict[str, list[str]] | None = None) -> None:  # fmt: skip
    """Synthetic shards ``data_dir/synthetic/<split>`` for each ``(split, scenes, seed)`` (112 x 84 frames,
    ``frames`` a scene; ``scene_types[split]``, where given, the types its scenes cycle through, else all
    four); a split whose ``index.json`` exists is kept (a rerun makes nothing twice), unless it holds other
    scene types (one ``error:`` line)."""
    for split, scenes, seed in splits:
        out = data_dir / "synthetic" / split
        want = list((scene_types or {}).get(split) or SCENE_TYPES)
        if (out / "index.json").is_file():
            record = out / "generator.json"  # data_prep.synthetic's record of what it made
            made = json.loads(record.read_text()).get("scene_types", list(SCENE_TYPES)) if record.is_file() \
                else want
            if made != want:
                fail(f"{out} holds scenes of the types {made}, not {want}; use another --out or delete it")
            continue
        cmd = [sys.executable, "-m", "data_prep.synthetic", "mode=shards", f"out={out}", f"scenes={scenes}",
               f"seed={seed}", f"frames={frames}", f"chunk={frames}", "width=112", "height=84",
               "scenes_per_shard=8"]  # fmt: skip
        if scene_types and split in scene_types:
            cmd.append("scene_types=[" + ",".join(scene_types[split]) + "]")
        _run(cmd, data_dir / f"make_{split}.log", env)


def parse_scene_types(value: Any, what: str) -> list[str]:
    """``object``, ``object,indoor``, ``[object,indoor]`` or a list -> distinct known scene types, or one
    ``error:`` line naming ``what``."""
    from amb3r.data.shards import SCENE_TYPES

    if isinstance(value, str):  # not JSON: the names come unquoted from a command line
        value = [t.strip().strip("'\"") for t in value.strip().strip("[]").split(",")]
    if not (isinstance(value, list) and value and len(set(value)) == len(value)
            and all(t in SCENE_TYPES for t in value)):  # fmt: skip
        fail(f"{what}: must be a non-empty list of distinct types from {list(SCENE_TYPES)}, e.g. object or "
             "object,indoor")  # fmt: skip
    return [str(t) for t in value]


def make_data(data_dir: Path, train_scenes: int, val_scenes: int, env: dict[str, str],
              backend_scenes: int = 0, scene_types: list[str] | None = None,
              frontend_scene_types: list[str] | None = None, test_scenes: int = 0) -> None:  # fmt: skip
    """Synthetic shards under ``data_dir/synthetic/{train,val,backend,test}``: the front-end's training
    scenes (of ``frontend_scene_types``), the validation scenes (curves, checkpoint selection), the back-end
    stage's own training scenes and the held-out evaluation scenes, seen by no stage (of ``scene_types``),
    one seed each; ``None`` is all four types."""
    splits = [("train", train_scenes, 0), ("val", val_scenes, 1)]
    if backend_scenes > 0:
        splits.append(("backend", backend_scenes, 2))
    if test_scenes > 0:
        splits.append(("test", test_scenes, 3))
    types = {"val": scene_types, "backend": scene_types, "test": scene_types, "train": frontend_scene_types}
    make_shards(data_dir, splits, env, scene_types={k: v for k, v in types.items() if v})


def train_stage(task: str, out: Path, data_dir: Path, scale: float, extra: list[str], env: dict[str, str],
                threads: int) -> dict:  # fmt: skip
    st = STAGES[task]
    samples = max(int(round(st["samples"] * scale)), 4)
    epochs = max(int(round(st["epochs"] * min(scale, 1.0))) if scale < 1 else st["epochs"], 1)
    run_dir = out / task
    cmd = [sys.executable, "-m", "amb3r.cli.train", "experiment=demo", f"task={task}",
           f"paths.data_dir={data_dir}", f"hydra.run.dir={run_dir}", f"threads={threads}",
           f"data.samples_per_epoch={samples}", f"trainer.max_epochs={epochs}",
           f"task.optimizer.lr={st['lr']}", "callbacks.progress_bar.refresh_rate=0", *st.get("overrides", []),
           *extra]  # fmt: skip
    if st.get("fresh_scenes") and (data_dir / "synthetic" / "backend" / "index.json").is_file():
        cmd.append(f"data.train.0.path={data_dir / 'synthetic' / 'backend'}")
    t0 = time.time()
    _run(cmd, out / f"{task}.log", env)
    summary = json.loads((run_dir / "summary.json").read_text())
    summary["seconds"] = round(time.time() - t0, 1)
    return summary


def evaluate(checkpoint: Path, data_dir: Path, samples: int, views: int) -> dict[str, dict[str, float]]:
    """Front-end alone vs with the back-end on the held-out ``test`` scenes (the trained AMB3R with its
    scale head); no stage saw them, not even for checkpoint selection (that is ``val``)."""
    import numpy as np
    import torch
    from hydra import compose, initialize_config_dir

    from amb3r.cli._common import config_dir
    from amb3r.data import ShardTrainingSet
    from amb3r.models import build
    from amb3r.models.amb3r import load_amb3r_weights
    from amb3r.training.metrics import batch_metrics

    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["experiment=demo", f"paths.data_dir={data_dir}"])
    model = build(cfg.model)
    load_amb3r_weights(model, checkpoint)
    model.metric_scale = True
    model.eval()
    w, h = cfg.data.val_resolution
    ds = ShardTrainingSet(
        [{"name": "synthetic", "path": str(data_dir / "synthetic" / "test")}], samples_per_epoch=samples,
        batch_size=1, views=(views, views), resolutions=[(w, h)], shuffle_buffer=1, seed=12345,
    )  # fmt: skip
    rows: dict[str, list[dict[str, float]]] = {r: [] for r in ROWS}
    scenes: list[str] = []
    types: list[str] = []
    with torch.no_grad():
        for batch in ds:
            preds = model(batch["images"])
            rows["frontend"].extend(batch_metrics(preds[0], batch))
            rows["backend"].extend(batch_metrics(preds[-1], batch))
            scenes.extend(str(x) for x in batch["scene"])
            types.extend(str(x) for x in batch["scene_type"])
    out: dict[str, Any] = {}
    for r, items in rows.items():
        out[r] = {c: float(np.nanmean([x[c] for x in items])) for c in COLUMNS}
        out[r]["samples"] = len(items)
    out["change"] = backend_change(rows, scenes, types)
    out["scenes"] = sorted(set(scenes))
    return out


def backend_change(
    rows: dict[str, list[dict[str, float]]], scenes: list[str], types: list[str], rounds: int = 2000
) -> dict[str, dict[str, dict[str, float]]]:
    """The back-end's relative change against the front-end alone per metric, with a 95 % paired
    scene-bootstrap interval: over all held-out scenes and within each scene type (the back-ends'
    gains differ by scene type: docs/ablations.md). ``{"all" | type: {metric: {mean, lo, hi, scenes}}}``."""
    from amb3r.metrics.bootstrap import paired_relative_bootstrap, paired_relative_by_group
    from amb3r.training.metrics import RELATIVE_CHANGE_MIN_BASE

    change: dict[str, dict[str, dict[str, float]]] = {"all": {}}
    for c in COLUMNS:
        base = [x[c] for x in rows["frontend"]]
        other = [x[c] for x in rows["backend"]]
        floor = RELATIVE_CHANGE_MIN_BASE.get(c, 0.0)
        change["all"][c] = paired_relative_bootstrap(base, other, scenes, rounds=rounds, min_base=floor)
        for kind, d in paired_relative_by_group(base, other, scenes, types, rounds=rounds,
                                                min_base=floor).items():  # fmt: skip
            change.setdefault(kind, {})[c] = d
    return change


def _pct(d: dict[str, float]) -> str:
    from amb3r.metrics.bootstrap import excludes_zero

    star = "*" if excludes_zero(d) else " "
    if not math.isfinite(d["mean"]):
        return f"{'n/a':>22s}"
    return f"{100 * d['mean']:+6.1f}{star}[{100 * d['lo']:+5.1f},{100 * d['hi']:+5.1f}]".rjust(22)


def format_table(results: dict[str, Any]) -> str:
    head = f"{'':10s}" + "".join(f"{c:>22s}" for c in COLUMNS)
    lines = [head, "-" * len(head)]
    for r in ROWS:
        lines.append(f"{r:10s}" + "".join(f"{results[r][c]:22.4f}" for c in COLUMNS))
    lines += ["", "back-end vs front-end alone, % [95 % paired scene-bootstrap interval], * = excludes zero",
              "(abs_rel, pointmap_err, metric_scale_err: negative is better; delta_1_25, auc_30: positive)",
              head, "-" * len(head)]  # fmt: skip
    for group, change in results["change"].items():
        lines.append(f"{group:10s}" + "".join(_pct(change[c]) for c in COLUMNS))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="outputs/demo", help="output folder (results.json, runs, logs)")
    p.add_argument("--scale", type=float, default=1.0, help="training samples per stage x this")
    p.add_argument("--train-scenes", type=int, default=32)
    p.add_argument("--val-scenes", type=int, default=32, help="validation scenes (checkpoint selection)")
    p.add_argument("--test-scenes", type=int, default=32, help="held-out evaluation scenes")
    p.add_argument("--backend-scenes", type=int, default=None,
                   help="the back-end stage's own training scenes (default: 8 x --train-scenes)")  # fmt: skip
    p.add_argument("--eval-samples", type=int, default=64)
    p.add_argument("--frontend-scene-types", default=",".join(FRONTEND_SCENE_TYPES),
                   help=f"the front-end's training scene types (default {','.join(FRONTEND_SCENE_TYPES)})")
    p.add_argument("--scene-types", default=",".join(BACKEND_SCENE_TYPES),
                   help="the back-end's training and the held-out scene types "
                        f"(default {','.join(BACKEND_SCENE_TYPES)})")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="the training seed of every stage (seed=)")
    p.add_argument("--threads", type=int, default=int(os.environ.get("AMB3R_DEMO_THREADS", "2")))
    a = p.parse_args(argv)
    ft = a.frontend_scene_types
    front_types = parse_scene_types(ft, f"--frontend-scene-types={ft}")
    types = parse_scene_types(a.scene_types, f"--scene-types={a.scene_types}")
    counts = (a.train_scenes, a.val_scenes, a.test_scenes, a.eval_samples, a.threads)
    if a.scale <= 0 or min(counts) < 1 or a.seed < 0:
        fail("--scale must be > 0, --train-scenes, --val-scenes, --test-scenes, --eval-samples, --threads "
             "at least 1 and --seed >= 0")  # fmt: skip
    out = Path(a.out).resolve()
    data_dir = out / "data"
    env = dict(os.environ)
    env.setdefault("WANDB_MODE", "offline")
    env.setdefault("OMP_NUM_THREADS", str(a.threads))
    t0 = time.time()
    print(f"[demo] synthetic shards -> {data_dir}", flush=True)
    backend_scenes = 8 * a.train_scenes if a.backend_scenes is None else a.backend_scenes
    make_data(data_dir, a.train_scenes, a.val_scenes, env, backend_scenes, types, front_types, a.test_scenes)
    stages = {}
    print("[demo] 1/3 front-end (task=frontend)", flush=True)
    seed = [f"seed={a.seed}"]
    stages["frontend"] = train_stage("frontend", out, data_dir, a.scale, seed, env, a.threads)
    front = stages["frontend"]["export"]
    print(f"[demo]     {stages['frontend']['seconds']} s, export {front}", flush=True)
    print("[demo] 2/3 back-end (task=backend, front-end frozen)", flush=True)
    stages["backend"] = train_stage("backend", out, data_dir, a.scale,
                                    [*seed, f"task.frontend_checkpoint={front}"], env, a.threads)  # fmt: skip
    back = stages["backend"]["export"]
    print(f"[demo]     {stages['backend']['seconds']} s, export {back}", flush=True)
    print("[demo] 3/3 metric scale head (task=scale_head)", flush=True)
    stages["scale_head"] = train_stage("scale_head", out, data_dir, a.scale,
                                       [*seed, f"task.checkpoint={back}"], env, a.threads)  # fmt: skip
    final = stages["scale_head"]["export"]
    print(f"[demo]     {stages['scale_head']['seconds']} s, export {final}", flush=True)
    print("[demo] evaluating on held-out synthetic scenes", flush=True)
    import torch

    torch.set_num_threads(a.threads)
    results = evaluate(Path(final), data_dir, a.eval_samples, views=4)
    table = format_table(results)
    print(table, flush=True)
    report = {
        **{r: {c: results[r][c] for c in ("abs_rel", "delta_1_25", "pointmap_err", "metric_scale_err")}
           for r in ROWS},
        "auc_30": {r: results[r]["auc_30"] for r in ROWS},
        "eval_samples": results["frontend"]["samples"],
        "eval_scenes": results["scenes"],
        # relative change, 95 % paired scene-bootstrap interval: over all held-out scenes and per scene type
        "change_vs_frontend": results["change"],
        "backend_improves": {
            "abs_rel": results["backend"]["abs_rel"] < results["frontend"]["abs_rel"],
            "delta_1_25": results["backend"]["delta_1_25"] > results["frontend"]["delta_1_25"],
            "pointmap_err": results["backend"]["pointmap_err"] < results["frontend"]["pointmap_err"],
        },
        "stages": {k: {"seconds": v["seconds"], "global_step": v["global_step"], "export": v.get("export")}
                   for k, v in stages.items()},
        "seconds": round(time.time() - t0, 1),
        "scale": a.scale,
        "scene_types": {"frontend": front_types, "backend_and_eval": types},
        "seed": a.seed,
    }  # fmt: skip
    atomic_write_json(out / "results.json", report)
    print(f"[demo] {report['seconds']} s in all; results in {out / 'results.json'}", flush=True)
    return report


if __name__ == "__main__":
    main()
