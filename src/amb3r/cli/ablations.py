"""The back-end ablation study (``make ablations``; ``python -m amb3r.cli.ablations [--size S] [--out DIR]``).

Stages (each kept in ``--out``; a rerun skips the finished ones and says so):

1. ``data``: procedural synthetic shards (``data_prep.synthetic``) in four disjoint splits, one seed each:
   ``train`` (the front-end's scenes), ``backend`` (the sweep's training scenes, which the front-end never
   saw), ``val`` (validation during training, for the curves and checkpoint selection) and ``test`` (the
   held-out scenes of the table, seen by no stage); ``scene_types`` (back-end, val, test) and
   ``frontend_scene_types`` pick the scene types each cycles through (default all four).
2. ``frontend``: one small front-end (``amb3r-train experiment=demo task=frontend``), whose export becomes
   ``<out>/frontend/weights/VGGT.pt``, the checkpoint every ablation experiment starts from
   (``paths.checkpoint_dir``).
3. ``sweep``: ONE Hydra multirun ``amb3r-train -m experiment=ablation_no_backend,ablation_2d_backend,
   paper_backend,ablation_no_zero_conv,ablation_no_scale_align`` (the paper's ablation configs and the full
   model, unchanged) with the size's overrides (tiny model, CPU, synthetic data, samples, epochs, lr);
   only the variants without a ``summary.json`` are (re)run.
4. ``eval``: every variant on the ``test`` scenes (the same samples for all); the ``frontend`` row is the
   front-end alone (prediction #0 of the full model, i.e. the small front-end as trained).
5. ``report``: ``table.md`` and ``results.json`` (depth abs-rel, δ<1.25, point-map error, camera AUC@30,
   each the mean over scenes with a 95 % scene-bootstrap interval, and the paired relative change against
   the front-end alone) and ``curves.png`` (validation curves per variant; ``curves.json`` always).

``--size`` picks the preset (``tiny``: the test's seconds-long run; ``small``: 7.7 minutes on 2 idle
cores with ``--threads 2``, ~30 on a quarter of a busy core (docs/ablations.md); ``full``: ~60 minutes on
2 idle cores, estimated from the small run's stages, not measured). Every preset field can be
overridden with ``--set KEY=VALUE``, ``--sweep-override`` passes extra Hydra overrides to every sweep
job (e.g. ``model.backend.voxel_size=0.1``) and ``--only`` runs a subset of the variants (with
``backend_3d``). The reference defaults stay in the experiment configs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from amb3r.cli._common import fail
from amb3r.cli.demo import SCENE_TYPES, _run, make_shards, parse_scene_types
from amb3r.utils.files import atomic_write_json, atomic_write_text

# table row -> the experiment config the sweep runs for it (conf/experiment/<name>.yaml)
VARIANTS: dict[str, str] = {
    "no_backend": "ablation_no_backend",
    "backend_2d": "ablation_2d_backend",
    "backend_3d": "paper_backend",
    "3d_no_zero_conv": "ablation_no_zero_conv",
    "3d_no_scale_align": "ablation_no_scale_align",
}
ROWS = ("frontend", *VARIANTS)
COLUMNS = ("abs_rel", "delta_1_25", "pointmap_err", "auc_30")
HIGHER_IS_BETTER = {"abs_rel": False, "delta_1_25": True, "pointmap_err": False, "auc_30": True}
LABELS = {"abs_rel": "abs-rel", "delta_1_25": "δ<1.25", "pointmap_err": "pointmap err", "auc_30": "AUC@30"}
ROW_NOTES = {
    "frontend": "front-end alone (the small front-end as trained)",
    "no_backend": "w/o back-end: front-end fine-tuned with the sweep's data and budget",
    "backend_2d": "2-D back-end (attention on the patch grid)",
    "backend_3d": "3-D PTv3 back-end (the full model)",
    "3d_no_zero_conv": "3-D w/o zero conv (residual injections)",
    "3d_no_scale_align": "3-D w/o scale alignment (raw prediction supervised)",
}

# the scene types each split's scenes cycle through (data_prep.synthetic scene_types=): the front-end's
# training split, and the back-end / validation / test splits (a study on one type keeps the front-end)
_ALL_TYPES = {"frontend_scene_types": list(SCENE_TYPES), "scene_types": list(SCENE_TYPES)}
# samples are per epoch; views are (min, max) frames per training sample
SIZES: dict[str, dict[str, Any]] = {
    "tiny": {
        "train_scenes": 2,
        "backend_scenes": 2,
        "val_scenes": 1,
        "test_scenes": 2,
        "frames": 6,
        "frontend_samples": 4,
        "frontend_epochs": 1,
        "frontend_lr": 1.0e-3,
        "frontend_views": [2, 3],
        "sweep_samples": 2,
        "sweep_epochs": 1,
        "sweep_lr": 2.0e-3,
        "sweep_views": [2, 3],
        "val_samples": 2,
        "val_views": 2,
        "eval_samples": 4,
        "eval_views": 2,
        "bootstrap": 100,
        **_ALL_TYPES,
    },
    "small": {
        "train_scenes": 32,
        "backend_scenes": 128,
        "val_scenes": 8,
        "test_scenes": 32,
        "frames": 24,
        "frontend_samples": 200,
        "frontend_epochs": 6,
        "frontend_lr": 1.0e-3,
        "frontend_views": [3, 4],
        "sweep_samples": 48,
        "sweep_epochs": 3,
        "sweep_lr": 2.0e-3,
        "sweep_views": [3, 4],
        "val_samples": 8,
        "val_views": 4,
        "eval_samples": 64,
        "eval_views": 4,
        "bootstrap": 2000,
        **_ALL_TYPES,
    },
    "full": {
        "train_scenes": 32,
        "backend_scenes": 256,
        "val_scenes": 16,
        "test_scenes": 48,
        "frames": 24,
        "frontend_samples": 200,
        "frontend_epochs": 14,
        "frontend_lr": 1.0e-3,
        "frontend_views": [3, 4],
        "sweep_samples": 200,
        "sweep_epochs": 10,
        "sweep_lr": 2.0e-3,
        "sweep_views": [3, 4],
        "val_samples": 16,
        "val_views": 4,
        "eval_samples": 96,
        "eval_views": 4,
        "bootstrap": 2000,
        **_ALL_TYPES,
    },
}
RESOLUTION = (56, 42)  # (W, H) of every stage, as the demo


def _say(msg: str) -> None:
    print(f"[ablations] {msg}", flush=True)


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def settings(size: str, sets: list[str]) -> dict[str, Any]:
    """The preset ``size`` with ``KEY=VALUE`` overrides (values parsed as JSON: ``frontend_views=[3,4]``)."""
    if size not in SIZES:
        fail(f"--size must be one of {sorted(SIZES)}, got {size!r}")
    cfg = dict(SIZES[size])
    for item in sets:
        key, sep, value = item.partition("=")
        if not sep or key not in cfg:
            fail(f"--set {item!r}: expected KEY=VALUE with KEY one of {sorted(cfg)}")
        new = _parse_value(value)
        old = cfg[key]
        if key.endswith("scene_types"):
            cfg[key] = parse_scene_types(new, f"--set {item!r}")
            continue
        ok = (
            isinstance(new, list)
            if isinstance(old, list)
            else isinstance(new, (int, float)) and not isinstance(new, bool)
        )
        if not ok or (isinstance(new, (int, float)) and new <= 0):
            fail(f"--set {key}={value!r}: must be a positive number like {old!r}")
        cfg[key] = type(old)(new) if not isinstance(old, list) else [int(v) for v in new]
    if cfg["test_scenes"] < 1 or cfg["eval_samples"] < 1:
        fail("test_scenes and eval_samples must be at least 1")
    return cfg


def _views(v: list[int]) -> str:
    return f"[{int(v[0])},{int(v[1])}]"


def _common_data_overrides(cfg: dict[str, Any], data_dir: Path, threads: int) -> list[str]:
    w, h = RESOLUTION
    return [
        f"paths.data_dir={data_dir}",
        f"threads={threads}",
        f"data.val.0.path={data_dir / 'synthetic' / 'val'}",
        f"data.val_samples={cfg['val_samples']}",
        f"data.val_views={cfg['val_views']}",
        f"data.resolutions=[[{w},{h}]]",
        f"data.val_resolution=[{w},{h}]",
        "data.num_workers=0",
        "data.batch_size=2",
        "data.shuffle_buffer=4",
        "callbacks.progress_bar.refresh_rate=0",
    ]


def sweep_overrides(cfg: dict[str, Any], data_dir: Path, weights_dir: Path, threads: int) -> list[str]:
    """What turns the paper-scale ablation experiments into this size's runs (the same for every job)."""
    return [
        "model=amb3r_tiny",
        "data=synthetic",
        "trainer=cpu",
        "logger=csv",
        "callbacks=default",
        f"paths.checkpoint_dir={weights_dir}",
        f"data.train.0.path={data_dir / 'synthetic' / 'backend'}",
        *_common_data_overrides(cfg, data_dir, threads),
        f"data.samples_per_epoch={cfg['sweep_samples']}",
        f"data.views={_views(cfg['sweep_views'])}",
        "trainer.devices=1",
        "trainer.num_nodes=1",
        "trainer.precision=32-true",
        "trainer.accumulate_grad_batches=1",
        f"trainer.max_epochs={cfg['sweep_epochs']}",
        "trainer.log_every_n_steps=4",
        "trainer.num_sanity_val_steps=0",
        "trainer.enable_model_summary=false",
        "model.frontend.autocast_dtype=null",
        "model.frontend.frames_chunk_size=null",
        "model.frontend.activation_checkpointing=false",
        f"task.optimizer.lr={cfg['sweep_lr']}",
        "task.optimizer.min_lr=1.0e-5",
        "task.optimizer.warmup_epochs=0.25",
        "task.optimizer.weight_decay=0.0",
    ]


def _read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.is_file() else {}


def _variant_dir(out: Path, row: str) -> Path:
    return out / "sweep" / VARIANTS[row]


def stage_data(cfg: dict[str, Any], data_dir: Path, env: dict[str, str]) -> None:
    splits = [
        ("train", cfg["train_scenes"], 0),
        ("val", cfg["val_scenes"], 1),
        ("backend", cfg["backend_scenes"], 2),
        ("test", cfg["test_scenes"], 3),
    ]
    types = {s: cfg["scene_types"] for s in ("val", "backend", "test")}
    types["train"] = cfg["frontend_scene_types"]
    make_shards(data_dir, splits, env, frames=int(cfg["frames"]), scene_types=types)


def stage_frontend(cfg: dict[str, Any], out: Path, data_dir: Path, env: dict[str, str], threads: int) -> Path:
    """Train the small front-end; returns ``<out>/frontend/weights/VGGT.pt`` (its export as a .pt)."""
    run_dir = out / "frontend"
    weights = run_dir / "weights" / "VGGT.pt"
    summary = run_dir / "summary.json"
    if not summary.is_file():
        if run_dir.exists():
            shutil.rmtree(run_dir)  # an interrupted run: start it again
        cmd = [
            sys.executable,
            "-m",
            "amb3r.cli.train",
            "experiment=demo",
            "task=frontend",
            f"hydra.run.dir={run_dir}",
            f"data.train.0.path={data_dir / 'synthetic' / 'train'}",
            *_common_data_overrides(cfg, data_dir, threads),
            f"data.samples_per_epoch={cfg['frontend_samples']}",
            f"data.views={_views(cfg['frontend_views'])}",
            f"trainer.max_epochs={cfg['frontend_epochs']}",
            f"task.optimizer.lr={cfg['frontend_lr']}",
        ]
        _run(cmd, out / "logs" / "frontend.log", env)
    if not weights.is_file():
        from amb3r.io.checkpoints import read_state_dict
        from amb3r.training.modules import export_state_dict

        export = json.loads(summary.read_text())["export"]
        tmp = weights.with_name("VGGT.tmp.pt")
        export_state_dict(read_state_dict(export), tmp)
        os.replace(tmp, weights)
    return weights


def pending_variants(out: Path, variants: list[str]) -> list[str]:
    return [r for r in variants if not (_variant_dir(out, r) / "summary.json").is_file()]


def stage_sweep(
    cfg: dict[str, Any],
    out: Path,
    data_dir: Path,
    weights: Path,
    env: dict[str, str],
    threads: int,
    extra: list[str],
    variants: list[str],
) -> list[str]:
    """One multirun over the unfinished variants; returns the rows it ran."""
    todo = pending_variants(out, variants)
    if not todo:
        return []
    for r in todo:  # an interrupted job's folder: its stale checkpoints would be picked up
        if _variant_dir(out, r).exists():
            shutil.rmtree(_variant_dir(out, r))
    cmd = [
        sys.executable,
        "-m",
        "amb3r.cli.train",
        "-m",
        "experiment=" + ",".join(VARIANTS[r] for r in todo),
        *sweep_overrides(cfg, data_dir, weights.parent, threads),
        *extra,
        f"hydra.sweep.dir={out / 'sweep'}",
        "hydra.sweep.subdir=${run_name}",
    ]
    log_path = out / "logs" / "sweep.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    launch = re.compile(r"#(\d+) : (.*)$")
    t0 = time.time()
    started: list[tuple[str, float]] = []
    exp_row = {VARIANTS[r]: r for r in todo}
    with log_path.open("w") as log:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True)
        assert proc.stdout is not None
        for line in proc.stdout:
            log.write(line)
            log.flush()
            m = launch.search(line)
            if m:
                exp = next(
                    (s.split("=", 1)[1] for s in m.group(2).split() if s.startswith("experiment=")), "?"
                )
                at = time.time() - t0
                started.append((exp_row.get(exp, exp), time.time()))
                _say(f"  sweep job {int(m.group(1)) + 1}/{len(todo)}: {exp} (started at +{at:.0f} s)")
        rc = proc.wait()
    ends = [t for _, t in started[1:]] + [time.time()]
    seconds = _read_json(out / "sweep_seconds.json")
    seconds.update({r: round(e - t, 1) for (r, t), e in zip(started, ends)})
    atomic_write_json(out / "sweep_seconds.json", seconds)
    if rc != 0:
        print(log_path.read_text()[-4000:], file=sys.stderr)
        fail(f"the sweep failed (exit {rc}); its log: {log_path}")
    return todo


def _eval_set(cfg: dict[str, Any], data_dir: Path) -> Any:
    from amb3r.data import ShardTrainingSet

    n = int(cfg["eval_views"])
    return ShardTrainingSet(
        [{"name": "synthetic", "path": str(data_dir / "synthetic" / "test")}],
        samples_per_epoch=int(cfg["eval_samples"]),
        batch_size=1,
        views=(n, n),
        resolutions=[RESOLUTION],
        shuffle_buffer=1,
        seed=4321,
    )


def evaluate_variant(row: str, out: Path, cfg: dict[str, Any], data_dir: Path) -> dict[str, Any]:
    """Per-sample metrics of one variant on the test scenes (front-end and final prediction)."""
    import torch
    from omegaconf import OmegaConf

    from amb3r.models import build
    from amb3r.training.metrics import batch_metrics
    from amb3r.training.modules import ground_truth_backend_points

    run = _variant_dir(out, row)
    summary = json.loads((run / "summary.json").read_text())
    run_cfg = OmegaConf.load(run / ".hydra" / "config.yaml")
    mcfg = run_cfg.model
    # a back-end trained on the ground-truth points (the oracle diagnostic) is evaluated on them too
    oracle_input = run_cfg.task.get("backend_input", "prediction") == "ground_truth"
    if summary["task"] == "frontend":
        mcfg.frontend.checkpoint = summary["export"]
    else:
        mcfg.checkpoint = summary["export"]
    model = build(mcfg)
    model.metric_scale = False
    model.eval()
    scenes: list[str] = []
    scene_types: list[str] = []
    front: list[dict[str, float]] = []
    final: list[dict[str, float]] = []
    with torch.no_grad():
        for batch in _eval_set(cfg, data_dir):
            points = ground_truth_backend_points(batch) if oracle_input else None
            preds = model(batch["images"], backend_points=points)
            scenes.extend(str(s) for s in batch["scene"])
            scene_types.extend(str(t) for t in batch["scene_type"])
            front.extend(batch_metrics(preds[0], batch))
            final.extend(batch_metrics(preds[-1], batch))
    return {"row": row, "scenes": scenes, "scene_types": scene_types, "frontend": front, "final": final}


def stage_eval(
    out: Path, cfg: dict[str, Any], data_dir: Path, variants: list[str]
) -> dict[str, dict[str, Any]]:
    evals = {}
    for row in variants:
        path = out / "eval" / f"{row}.json"
        if path.is_file():
            _say(f"  eval {row}: kept ({path})")
        else:
            t0 = time.time()
            atomic_write_json(path, evaluate_variant(row, out, cfg, data_dir))
            _say(f"  eval {row}: {time.time() - t0:.0f} s")
        evals[row] = json.loads(path.read_text())
    return evals


def _row_values(evals: dict[str, dict[str, Any]], row: str, col: str) -> list[float]:
    if row == "frontend":
        return [m[col] for m in evals["backend_3d"]["frontend"]]
    return [m[col] for m in evals[row]["final"]]


def summarise(evals: dict[str, dict[str, Any]], rounds: int) -> dict[str, Any]:
    """Mean over scenes with a 95 % scene-bootstrap interval per row and metric, and the paired relative
    change of each row against the front-end alone."""
    from amb3r.metrics.bootstrap import paired_relative_bootstrap, scene_bootstrap
    from amb3r.training.metrics import RELATIVE_CHANGE_MIN_BASE

    scenes = evals["backend_3d"]["scenes"]
    for row, e in evals.items():
        if e["scenes"] != scenes:
            fail(f"eval/{row}.json saw other samples than backend_3d's; delete it and rerun")
    rows: dict[str, Any] = {}
    for row in ("frontend", *evals):
        rows[row] = {"note": ROW_NOTES[row], "metrics": {}, "change_vs_frontend": {}}
        for col in COLUMNS:
            vals = _row_values(evals, row, col)
            rows[row]["metrics"][col] = scene_bootstrap(vals, scenes, rounds=rounds)
            if row != "frontend":
                base = _row_values(evals, "frontend", col)
                rows[row]["change_vs_frontend"][col] = paired_relative_bootstrap(
                    base, vals, scenes, rounds=rounds, min_base=RELATIVE_CHANGE_MIN_BASE.get(col, 0.0)
                )
    return {"rows": rows, "eval_samples": len(scenes), "eval_scenes": len(set(scenes)),
            "by_scene_type": by_scene_type(evals, rounds)}  # fmt: skip


def by_scene_type(evals: dict[str, dict[str, Any]], rounds: int) -> dict[str, Any] | None:
    """The paired change against the front-end alone within each scene type (indoor, object, ...):
    ``{type: {"samples", "scenes", "frontend": {col: mean}, "change_vs_frontend": {row: {col: ...}}}}``.
    None for eval files written before scene types were recorded (delete ``eval/`` to re-evaluate)."""
    from amb3r.metrics.bootstrap import paired_relative_by_group, scene_means
    from amb3r.training.metrics import RELATIVE_CHANGE_MIN_BASE

    types = evals["backend_3d"].get("scene_types")
    if not types or any(e.get("scene_types") != types for e in evals.values()):
        return None
    scenes = evals["backend_3d"]["scenes"]
    members = {kind: [i for i, t in enumerate(types) if t == kind] for kind in sorted(set(types))}
    out: dict[str, Any] = {
        kind: {"samples": len(idx), "scenes": len({scenes[i] for i in idx}), "frontend": {},
               "change_vs_frontend": {row: {} for row in evals}}
        for kind, idx in members.items()
    }  # fmt: skip
    for col in COLUMNS:
        base = _row_values(evals, "frontend", col)
        for kind, idx in members.items():
            _, means = scene_means([base[i] for i in idx], [scenes[i] for i in idx])
            out[kind]["frontend"][col] = float(means.mean()) if means.size else math.nan
        for row in evals:
            vals = _row_values(evals, row, col)
            floor = RELATIVE_CHANGE_MIN_BASE.get(col, 0.0)
            for kind, d in paired_relative_by_group(base, vals, scenes, types, rounds=rounds,
                                                    min_base=floor).items():  # fmt: skip
                out[kind]["change_vs_frontend"][row][col] = d
    return out


def _fmt(x: float, digits: int = 4) -> str:
    return "nan" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def format_table(res: dict[str, Any]) -> str:
    """The two Markdown tables: metrics [95 % CI] and the change vs the front-end alone in % [95 % CI]."""
    head = "| row | " + " | ".join(LABELS[c] for c in COLUMNS) + " |"
    sep = "|---|" + "---|" * len(COLUMNS)
    lines = [
        f"Held-out synthetic scenes: {res['eval_samples']} samples from {res['eval_scenes']} scenes; "
        "mean over scenes [95 % scene-bootstrap interval].",
        "",
        head,
        sep,
    ]
    rows = list(res["rows"])
    for row in rows:
        cells = [
            f"{_fmt(m['mean'])} [{_fmt(m['lo'])}, {_fmt(m['hi'])}]"
            for m in (res["rows"][row]["metrics"][c] for c in COLUMNS)
        ]
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Change against the front-end alone, % (paired scene bootstrap; for abs-rel and pointmap err "
        "negative is better, for δ<1.25 and AUC@30 positive). * = interval excludes zero.",
        "",
        head,
        sep,
    ]
    for row in rows[1:]:
        change = res["rows"][row]["change_vs_frontend"]
        lines.append(f"| {row} | " + " | ".join(_change(change[c]) for c in COLUMNS) + " |")
    kinds = res.get("by_scene_type")
    if kinds:
        lines += [
            "",
            "The same change within each scene type (the interval resamples that type's scenes):",
            "",
            "| scene type / row | " + " | ".join(LABELS[c] for c in COLUMNS) + " |",
            sep,
        ]
        for kind, e in kinds.items():
            for row, change in e["change_vs_frontend"].items():
                label = f"{kind} ({e['scenes']} scenes) / {row}"
                lines.append(f"| {label} | " + " | ".join(_change(change[c]) for c in COLUMNS) + " |")
    elif kinds is None:
        lines += ["", "(No per-scene-type table: the eval files predate scene types; delete eval/ to redo.)"]
    lines += ["", *(f"- `{r}`: {ROW_NOTES[r]}" for r in rows)]
    return "\n".join(lines) + "\n"


def _change(d: dict[str, float]) -> str:
    """A relative change in % with its interval; * when the interval excludes zero."""
    from amb3r.metrics.bootstrap import excludes_zero

    if not math.isfinite(d["mean"]):
        return "n/a"
    star = "*" if excludes_zero(d) else ""
    return f"{_fmt(100 * d['mean'], 1)}{star} [{_fmt(100 * d['lo'], 1)}, {_fmt(100 * d['hi'], 1)}]"


def read_curves(out: Path, variants: list[str]) -> dict[str, dict[str, list[float]]]:
    """Per variant the validation metrics per epoch from its CSV log: the variant's own prediction
    (``val/backend/*``, ``val/frontend/*`` for the front-end-only variant) and the front-end alone."""
    import csv

    curves: dict[str, dict[str, list[float]]] = {}
    for row in variants:
        files = sorted(_variant_dir(out, row).glob("csv/*/metrics.csv"))
        if not files:
            continue
        part = "frontend" if row == "no_backend" else "backend"
        series: dict[str, list[float]] = {"epoch": []}
        with files[-1].open() as f:
            for rec in csv.DictReader(f):
                if not rec.get(f"val/{part}/abs_rel"):
                    continue
                series["epoch"].append(float(rec.get("epoch") or len(series["epoch"])))
                for c in COLUMNS:
                    for key, name in ((f"val/{part}/{c}", c), (f"val/frontend/{c}", f"frontend_{c}")):
                        v = rec.get(key)
                        series.setdefault(name, []).append(float(v) if v else math.nan)
        curves[row] = series
    return curves


def write_curves(out: Path, curves: dict[str, dict[str, list[float]]]) -> str:
    """``curves.json`` always; ``curves.png`` when matplotlib is installed. Returns what was written."""
    atomic_write_json(out / "curves.json", curves)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.ticker import MaxNLocator
    except ImportError:
        return "curves.json (matplotlib is not installed: no curves.png)"
    fig, axes = plt.subplots(1, len(COLUMNS), figsize=(4.2 * len(COLUMNS), 3.6))
    for ax, c in zip(axes, COLUMNS):
        base = curves.get("backend_3d", {}).get(f"frontend_{c}")
        if base:
            ax.axhline(float(base[0]), color="k", ls="--", lw=1, label="front-end alone")
        for row, s in curves.items():
            if s.get(c):
                ax.plot(range(1, len(s[c]) + 1), s[c], marker="o", ms=3, label=row)
        ax.set_title(f"val {LABELS[c]}")
        ax.set_xlabel("epoch")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    tmp = out / "curves.tmp.png"
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, out / "curves.png")
    return "curves.png, curves.json"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    argv = list(sys.argv[1:] if argv is None else argv)
    argv = [
        f"--size={a.split('=', 1)[1]}" if a.startswith("size=") else a for a in argv
    ]  # size=tiny works too
    p = argparse.ArgumentParser(
        prog="python -m amb3r.cli.ablations",
        description=__doc__,
        epilog="Presets:\n" + "\n".join(f"  {k}: {json.dumps(v)}" for k, v in SIZES.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--size", default="small", help=f"preset, one of {sorted(SIZES)} (default small)")
    p.add_argument("--out", default="outputs/ablations", help="output folder (kept between runs)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a preset field")
    p.add_argument(
        "--sweep-override",
        action="append",
        default=[],
        metavar="HYDRA_OVERRIDE",
        help="extra override for every sweep job, e.g. model.backend.voxel_size=0.1",
    )
    p.add_argument(
        "--only", default="", metavar="ROW,ROW", help=f"a subset of {list(VARIANTS)} (with backend_3d)"
    )
    p.add_argument("--threads", type=int, default=int(os.environ.get("AMB3R_DEMO_THREADS", "1")))
    a = p.parse_args(argv)
    if a.threads < 1:
        fail("--threads must be at least 1")
    cfg = settings(a.size, a.set)
    variants = list(VARIANTS) if not a.only else [v.strip() for v in a.only.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or "backend_3d" not in variants:
        fail(f"--only {a.only!r}: a comma list of {list(VARIANTS)} that holds backend_3d (the front-end row "
             "is the full model's prediction #0)")  # fmt: skip
    variants = [v for v in VARIANTS if v in variants]
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    prev = out / "settings.json"
    mine = {"size": a.size, "settings": cfg, "sweep_overrides": a.sweep_override, "variants": variants}
    theirs = json.loads(prev.read_text()) if prev.is_file() else None
    if isinstance(theirs, dict) and isinstance(theirs.get("settings"), dict) and a.size in SIZES:
        # a study from before a preset field existed ran with its default
        theirs["settings"] = {**{k: SIZES[a.size][k] for k in _ALL_TYPES}, **theirs["settings"]}
    if theirs is not None and theirs != mine:
        fail(f"{out} holds a study with other settings ({prev}); use another --out or delete it")
    atomic_write_json(prev, mine)
    data_dir = out / "data"
    env = dict(os.environ)
    env.setdefault("WANDB_MODE", "offline")
    env.setdefault("OMP_NUM_THREADS", str(a.threads))
    t_all = time.time()
    # seconds of the stages' last real runs (a skipped stage keeps what its run took)
    timings: dict[str, Any] = _read_json(out / "stage_seconds.json")

    def stage(i: int, name: str, done: bool) -> tuple[str, float, bool]:
        _say(f"{i}/5 {name}: " + ("finished before, skipped" if done else "running"))
        return name.split()[0], time.time(), done

    def finish(started: tuple[str, float, bool]) -> None:
        name, t0, done = started
        if not done:
            timings[name] = round(time.time() - t0, 1)
            atomic_write_json(out / "stage_seconds.json", timings)

    splits = ("train", "val", "backend", "test")
    st = stage(1, "data", all((data_dir / "synthetic" / s / "index.json").is_file() for s in splits))
    stage_data(cfg, data_dir, env)
    finish(st)
    st = stage(2, "frontend", (out / "frontend" / "weights" / "VGGT.pt").is_file())
    weights = stage_frontend(cfg, out, data_dir, env, a.threads)
    finish(st)
    todo = pending_variants(out, variants)
    st = stage(3, f"sweep ({len(todo)} of {len(variants)} variants to train)", not todo)
    stage_sweep(cfg, out, data_dir, weights, env, a.threads, a.sweep_override, variants)
    finish(st)
    st = stage(4, "eval", all((out / "eval" / f"{r}.json").is_file() for r in variants))
    import torch

    torch.set_num_threads(a.threads)
    evals = stage_eval(out, cfg, data_dir, variants)
    finish(st)
    stage(5, "report", False)
    res = summarise(evals, int(cfg["bootstrap"]))
    table = format_table(res)
    written = write_curves(out, read_curves(out, variants))
    job_seconds = _read_json(out / "sweep_seconds.json")
    trained = {}
    for r in variants:
        s = json.loads((_variant_dir(out, r) / "summary.json").read_text())
        trained[r] = {"experiment": VARIANTS[r], "global_step": s["global_step"], "export": s.get("export"),
                      "train_seconds": job_seconds.get(r)}  # fmt: skip
    report = {
        **res,
        "size": a.size,
        "settings": cfg,
        "sweep_overrides": a.sweep_override,
        "variants": trained,
        "stage_seconds": timings,
        "seconds_this_run": round(time.time() - t_all, 1),
    }
    atomic_write_json(out / "results.json", report)
    atomic_write_text(out / "table.md", table)
    print(table, flush=True)
    took = report["seconds_this_run"]
    _say(f"wrote {out / 'table.md'}, {out / 'results.json'}, {written} ({took} s this run)")
    return report


if __name__ == "__main__":
    main()
