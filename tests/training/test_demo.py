"""`make demo`'s plumbing at a tiny scale: every stage runs, hands its export to the next, and the table's
rows come from the run (the real demo's numbers are in the README)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_demo_runs_all_stages_and_writes_results(tmp_path) -> None:
    env = dict(os.environ, OMP_NUM_THREADS="1", WANDB_MODE="offline")
    cmd = [sys.executable, "-m", "amb3r.cli.demo", "--out", str(tmp_path), "--scale", "0.02",
           "--train-scenes", "2", "--val-scenes", "1", "--test-scenes", "1", "--eval-samples", "2",
           "--threads", "1", "--frontend-scene-types", "indoor,driving", "--scene-types", "object",
           "--seed", "3"]  # fmt: skip
    run = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, (run.stdout + run.stderr)[-3000:]
    report = json.loads((tmp_path / "results.json").read_text())
    for row in ("frontend", "backend"):
        for key in ("abs_rel", "delta_1_25", "pointmap_err", "metric_scale_err"):
            assert math.isfinite(report[row][key]), (row, key)
        assert 0.0 <= report[row]["delta_1_25"] <= 1.0
    # the back-end row is a different prediction than the front-end's (its injections were trained)
    assert report["frontend"] != report["backend"]
    # the change with its interval, over all scenes and per scene type of the held-out samples
    change = report["change_vs_frontend"]
    assert "all" in change and len(change) >= 2
    for group in change.values():
        assert set(group) == {"abs_rel", "delta_1_25", "pointmap_err", "metric_scale_err", "auc_30"}
    d = change["all"]["abs_rel"]
    want = (report["backend"]["abs_rel"] - report["frontend"]["abs_rel"]) / report["frontend"]["abs_rel"]
    assert d["lo"] - 1e-9 <= d["mean"] <= d["hi"] + 1e-9 and abs(d["mean"] - want) < 1e-9  # one scene
    assert "paired scene-bootstrap" in run.stdout
    stages = report["stages"]
    assert list(stages) == ["frontend", "backend", "scale_head"]
    assert all(s["global_step"] > 0 and Path(s["export"]).is_file() for s in stages.values())
    for stage in stages:  # --seed is every stage's training seed
        assert "\nseed: 3\n" in (tmp_path / stage / ".hydra" / "config.yaml").read_text(), stage
    assert "frontend" in run.stdout and "backend" in run.stdout  # the printed table
    # the scene types asked for: the front-end's scenes, the back-end's and the held-out ones
    from amb3r.data.shards import iter_shard, read_index

    assert report["scene_types"] == {"frontend": ["indoor", "driving"], "backend_and_eval": ["object"]}
    data = tmp_path / "data" / "synthetic"
    types = {s: read_index(data / s)["scene_types"] for s in ("train", "val", "backend", "test")}
    assert types == {"train": {"indoor": 1, "driving": 1}, "val": {"object": 1}, "backend": {"object": 16},
                     "test": {"object": 1}}  # fmt: skip
    # the evaluation's scenes are the test split's, which no stage trained or selected on
    shards = read_index(data / "test")["shards"]
    test_scenes = {c.meta["scene"] for sh in shards for c in iter_shard(sh["url"])}
    assert set(report["eval_scenes"]) == test_scenes
    assert set(change) == {"all", "object"}
    # a rerun into the same folder asking for other scene types: refused, not a silent reuse of the data
    again = subprocess.run([*cmd[:3], "--out", str(tmp_path), "--scene-types", "indoor"], cwd=REPO, env=env,
                           capture_output=True, text=True, timeout=120)  # fmt: skip
    assert again.returncode == 2 and again.stderr.strip().startswith("error:") and "indoor" in again.stderr


def test_demo_refuses_bad_settings_in_one_line(tmp_path) -> None:
    for bad in (["--scene-types", "cave"], ["--frontend-scene-types", "object,object"], ["--scale", "0"],
                ["--seed", "-1"]):
        run = subprocess.run([sys.executable, "-m", "amb3r.cli.demo", "--out", str(tmp_path / "d"), *bad],
                             cwd=REPO, capture_output=True, text=True, timeout=120)  # fmt: skip
        assert run.returncode == 2 and run.stderr.strip().startswith("error:"), (bad, run.stderr)
        assert "Traceback" not in run.stderr and not (tmp_path / "d").exists(), bad
