"""`make ablations` at a tiny fraction of its size: every stage runs, the files and the table have their
structure, and a rerun resumes (finished stages are skipped, one removed variant is trained again alone).
No metric is asserted: the study is a benchmark (its numbers are in docs/ablations.md)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from amb3r.cli.ablations import COLUMNS, ROWS, VARIANTS, settings, stage_data
from amb3r.data.shards import read_index
from amb3r.metrics.bootstrap import (
    excludes_zero,
    paired_relative_bootstrap,
    paired_relative_by_group,
    scene_bootstrap,
)

REPO = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, OMP_NUM_THREADS="1", WANDB_MODE="offline")


def _run(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "amb3r.cli.ablations", *args]
    return subprocess.run(cmd, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=900)


def test_ablations_end_to_end_and_resume(tmp_path) -> None:
    out = tmp_path / "abl"
    first = _run("size=tiny", "--out", str(out), "--threads", "1")
    assert first.returncode == 0, (first.stdout + first.stderr)[-3000:]
    for name in ("table.md", "results.json", "curves.json", "settings.json"):
        assert (out / name).is_file(), name
    try:
        import matplotlib  # noqa: F401

        assert (out / "curves.png").stat().st_size > 0
    except ImportError:
        pass
    res = json.loads((out / "results.json").read_text())
    assert list(res["rows"]) == list(ROWS)
    assert res["eval_samples"] == 4 and res["eval_scenes"] == 2
    for row in ROWS:
        for col in COLUMNS:
            m = res["rows"][row]["metrics"][col]
            if math.isfinite(m["mean"]):
                assert m["lo"] - 1e-9 <= m["mean"] <= m["hi"] + 1e-9, (row, col, m)
        assert set(res["rows"][row]["change_vs_frontend"]) == (set() if row == "frontend" else set(COLUMNS))
    # every variant was trained by the one sweep, each in its experiment's folder
    for row, exp in VARIANTS.items():
        assert res["variants"][row]["experiment"] == exp and res["variants"][row]["global_step"] > 0
    assert first.stdout.count("sweep job") == len(VARIANTS)
    curves = json.loads((out / "curves.json").read_text())
    assert set(curves) == set(VARIANTS) and all(len(c["epoch"]) >= 1 for c in curves.values())
    table = (out / "table.md").read_text()
    tables = [[ln for ln in block.splitlines() if ln.startswith("| ")] for block in table.split("\n\n")]
    tables = [t for t in tables if t]
    assert len(tables) == 3
    assert [ln.split("|")[1].strip() for ln in tables[0][1:]] == list(ROWS)
    assert [ln.split("|")[1].strip() for ln in tables[1][1:]] == list(ROWS[1:])
    assert all(len(ln.split("|")) == len(COLUMNS) + 3 for t in tables for ln in t)
    # the third: the change within each scene type, every type of the test samples, every variant
    kinds = res["by_scene_type"]
    assert kinds and sum(k["samples"] for k in kinds.values()) == res["eval_samples"]
    assert all(set(k["change_vs_frontend"]) == set(VARIANTS) for k in kinds.values())
    assert len(tables[2]) == 1 + len(kinds) * len(VARIANTS)

    # resume: everything finished is kept; one variant removed is trained again, alone
    kept = {r: (out / "sweep" / VARIANTS[r] / "summary.json").stat().st_mtime_ns for r in VARIANTS}
    (out / "sweep" / VARIANTS["backend_2d"] / "summary.json").unlink()
    (out / "eval" / "backend_2d.json").unlink()
    # a study recorded before the scene-type fields existed ran with their defaults: still resumable
    record = json.loads((out / "settings.json").read_text())
    for key in ("scene_types", "frontend_scene_types"):
        del record["settings"][key]
    (out / "settings.json").write_text(json.dumps(record))
    second = _run("--size", "tiny", "--out", str(out), "--threads", "1")
    assert second.returncode == 0, (second.stdout + second.stderr)[-3000:]
    assert "1/5 data: finished before, skipped" in second.stdout
    assert "2/5 frontend: finished before, skipped" in second.stdout
    assert "sweep (1 of 5 variants to train)" in second.stdout
    assert second.stdout.count("sweep job") == 1 and "ablation_2d_backend" in second.stdout
    for r in VARIANTS:
        now = (out / "sweep" / VARIANTS[r] / "summary.json").stat().st_mtime_ns
        assert (now != kept[r]) == (r == "backend_2d"), r
    assert "eval no_backend: kept" in second.stdout
    # other settings in the same folder: refused in one line
    third = _run("--size", "tiny", "--out", str(out), "--set", "eval_samples=8")
    assert third.returncode == 2 and third.stderr.strip().startswith("error:")

    # a follow-up in its own folder on the same data and front-end (linked: stages 1-2 skipped), one
    # variant, one sweep override: the ground-truth-input oracle (H6 in docs/ablations.md)
    follow = tmp_path / "oracle"
    follow.mkdir()
    for stage in ("data", "frontend"):
        (follow / stage).symlink_to(out / stage)
    oracle = _run("--size", "tiny", "--out", str(follow), "--threads", "1", "--only", "backend_3d",
                  "--sweep-override", "task.backend_input=ground_truth")  # fmt: skip
    assert oracle.returncode == 0, (oracle.stdout + oracle.stderr)[-3000:]
    assert "2/5 frontend: finished before, skipped" in oracle.stdout and oracle.stdout.count("sweep job") == 1
    run_cfg = (follow / "sweep" / VARIANTS["backend_3d"] / ".hydra" / "config.yaml").read_text()
    assert "backend_input: ground_truth" in run_cfg
    res_o = json.loads((follow / "results.json").read_text())
    assert list(res_o["rows"]) == ["frontend", "backend_3d"]
    assert res_o["rows"]["frontend"]["metrics"] == res["rows"]["frontend"]["metrics"]  # the same front-end


def test_ablations_bad_settings_and_help() -> None:
    bad = _run("--size", "tiny", "--set", "nope=1")
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1].startswith("error:")
    assert "Traceback" not in bad.stderr
    only = _run("--size", "tiny", "--only", "backend_2d")  # the front-end row needs backend_3d
    assert only.returncode == 2 and only.stderr.strip().startswith("error:")
    help_ = _run("--help")
    assert help_.returncode == 0 and "--size" in help_.stdout and "tiny" in help_.stdout


def test_scene_types_pick_the_types_of_each_split(tmp_path) -> None:
    """``scene_types`` makes the back-end, validation and test splits of those types (a study on object
    scenes, say), ``frontend_scene_types`` the front-end's; the preset's default is all four."""
    assert settings("tiny", [])["scene_types"] == ["indoor", "object", "driving", "outdoor"]
    cfg = settings("tiny", ["scene_types=object", "frontend_scene_types=[driving,indoor]"])
    assert cfg["scene_types"] == ["object"] and cfg["frontend_scene_types"] == ["driving", "indoor"]
    stage_data(cfg, tmp_path, ENV)
    splits = ("train", "val", "backend", "test")
    types = {s: read_index(tmp_path / "synthetic" / s)["scene_types"] for s in splits}
    assert types == {"train": {"driving": 1, "indoor": 1}, "val": {"object": 1}, "backend": {"object": 2},
                     "test": {"object": 2}}  # fmt: skip
    for bad in ("scene_types=cave", "scene_types=[]", "frontend_scene_types=[object,object]"):
        with pytest.raises(SystemExit) as exc:
            settings("tiny", [bad])
        assert exc.value.code == 2, bad


def test_relative_change_of_a_near_zero_baseline_is_undefined() -> None:
    scenes = ["a", "a", "b", "b", "c", "c"]
    base, other = [1e-4, 1e-4, 0.0, 2e-4, 1e-4, 0.0], [3e-4, 3e-4, 1e-4, 1e-4, 0.0, 5e-4]
    assert paired_relative_bootstrap(base, other, scenes)["mean"] > 1.0  # +200 %: what min_base hides
    d = paired_relative_bootstrap(base, other, scenes, min_base=0.01)
    assert all(math.isnan(d[k]) for k in ("mean", "lo", "hi")) and not excludes_zero(d)
    big = [0.5, 0.4, 0.6, 0.5, 0.3, 0.4]
    kept = paired_relative_bootstrap(big, other, scenes, min_base=0.01)
    assert math.isfinite(kept["mean"]) and kept["lo"] <= kept["mean"] <= kept["hi"]
    # within groups, the floor applies to each group's own baseline
    by = paired_relative_by_group([*big[:4], *base[4:]], other, scenes, ["x"] * 4 + ["y"] * 2, min_base=0.01)
    assert math.isfinite(by["x"]["mean"]) and math.isnan(by["y"]["mean"])


def test_scene_bootstrap_resamples_scenes_not_samples() -> None:
    # scene a: 3 samples at 1, scene b: 1 sample at 3 -> mean over scenes 2, not the sample mean 1.5
    r = scene_bootstrap([1.0, 1.0, 1.0, 3.0], ["a", "a", "a", "b"], rounds=500)
    assert r["mean"] == 2.0 and r["scenes"] == 2 and r["samples"] == 4
    assert 1.0 <= r["lo"] <= 2.0 <= r["hi"] <= 3.0
    same = scene_bootstrap([0.5] * 6, list("aabbcc"), rounds=100)
    assert same["lo"] == same["hi"] == 0.5
    assert math.isnan(scene_bootstrap([math.nan], ["a"])["mean"])


def test_paired_relative_bootstrap_is_paired() -> None:
    rng = np.random.default_rng(0)
    base = rng.uniform(0.5, 2.0, 40)  # scenes differ a lot, but `other` is 10 % lower on every one
    scenes = [f"s{i}" for i in range(40)]
    r = paired_relative_bootstrap(list(base), list(0.9 * base), scenes, rounds=500)
    assert abs(r["mean"] + 0.1) < 1e-12 and abs(r["lo"] + 0.1) < 1e-9 and abs(r["hi"] + 0.1) < 1e-9
    # unpaired noise of the same size: the interval is wide and holds zero
    r = paired_relative_bootstrap(list(base), list(rng.permutation(base)), scenes, rounds=500)
    assert r["lo"] < 0 < r["hi"]
    assert math.isnan(paired_relative_bootstrap([0.0, 0.0], [1.0, 1.0], ["a", "b"])["mean"])


def test_paired_relative_by_group_is_the_paired_change_within_each_group() -> None:
    rng = np.random.default_rng(1)
    base = list(rng.uniform(0.5, 2.0, 20))
    scenes = [f"s{i // 2}" for i in range(20)]  # 10 scenes of 2 samples
    groups = ["object" if i < 10 else "indoor" for i in range(20)]  # scenes 0-4 / 5-9
    other = [0.8 * b if g == "object" else b for b, g in zip(base, groups)]
    by = paired_relative_by_group(base, other, scenes, groups, rounds=300)
    assert list(by) == ["indoor", "object"] and by["object"]["scenes"] == by["indoor"]["scenes"] == 5
    assert abs(by["object"]["mean"] + 0.2) < 1e-12 and abs(by["object"]["hi"] + 0.2) < 1e-9
    assert by["indoor"]["mean"] == by["indoor"]["lo"] == by["indoor"]["hi"] == 0.0
    assert excludes_zero(by["object"]) and not excludes_zero(by["indoor"])
    assert not excludes_zero({"mean": math.nan, "lo": math.nan, "hi": math.nan})
    whole = paired_relative_bootstrap(base, other, scenes, rounds=300)
    assert by["object"]["mean"] < whole["mean"] < by["indoor"]["mean"]
