"""Start-up: the recipes' entry modules and their oracle runs import neither Lightning nor wandb.

Not timed (speed is in benchmarks/startup.py): a fresh interpreter imports the four recipe entry modules
(nothing heavy: no torch either, so ``--help`` stays fast), then runs each recipe on a tiny synthetic
folder with the oracle model, and reports which of the heavy modules it imported.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from data_prep.synthetic.generate import build_sequence, write_sequence

ROOT = Path(__file__).resolve().parents[2]

# prefix of the child scripts: run one console script in this interpreter, as its entry point would
_RUN = r"""
import json, runpy, sys
def run(name, args, out):
    sys.argv = [f"amb3r-{name}", *args, f"hydra.run.dir={out}/{name}"]
    try:
        runpy.run_module(f"amb3r.cli.{name}", run_name="__main__")
    except SystemExit as exc:
        if exc.code not in (0, None):
            raise
"""

_SCRIPT = _RUN + r"""
heavy = ("lightning", "pytorch_lightning", "wandb", "torch")
seen = {}
for name in ("vo", "sfm", "reconstruct", "eval"):
    __import__(f"amb3r.cli.{name}")
seen["import"] = [m for m in heavy if m in sys.modules]
seq, out = sys.argv[1], sys.argv[2]
runs = {
    "vo": [f"input={seq}", "model=oracle", "progress=false"],
    "sfm": [f"input={seq}", "model=oracle", "progress=false"],
    "reconstruct": [f"input={seq}", "model=oracle", "progress=false"],
    "eval": ["mode=ate", f"est={seq}/groundtruth.txt", f"gt={seq}/groundtruth.txt"],
}
for name, args in runs.items():
    run(name, args, out)
seen["runs"] = [m for m in heavy if m in sys.modules]
print(json.dumps(seen))
"""


def _seen(script: str, tmp_path: Path) -> dict:
    """Run ``script`` in a fresh interpreter on a tiny synthetic sequence; its last stdout line (JSON)."""
    seq = tmp_path / "seq"
    write_sequence(build_sequence("orbit", 12, 0, 32, 24), seq)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "src"), str(ROOT)]), OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-c", script, str(seq), str(tmp_path / "runs")],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_recipes_import_no_lightning_or_wandb(tmp_path):
    seen = _seen(_SCRIPT, tmp_path)
    assert seen["import"] == []  # entry modules alone: no torch, Lightning or wandb
    assert "torch" in seen["runs"]  # the runs did happen (the oracle pipelines compute with torch)
    assert not {"lightning", "pytorch_lightning", "wandb"} & set(seen["runs"])
    assert (tmp_path / "runs" / "vo" / "trajectory.txt").is_file()
    assert (tmp_path / "runs" / "sfm" / "sparse" / "0").is_dir()


_SCRIPT_LIGHT = _RUN + r"""
seq, out = sys.argv[1], sys.argv[2]
seen = {}
for name, args in {
    "eval": ["mode=ate", f"est={seq}/groundtruth.txt", f"gt={seq}/groundtruth.txt"],
    "vo": [f"input={seq}", "model=oracle", "progress=false"],
}.items():
    run(name, args, out)
    seen[name] = sorted(m for m in ("torch", "scipy", "scipy.spatial") if m in sys.modules)
print(json.dumps(seen))
"""


def test_ate_runs_without_torch_and_vo_without_scipy_spatial(tmp_path):
    """The ATE tool reads TUM files and aligns them without torch or SciPy (the quaternion conversions and
    Umeyama are NumPy code paths); the VO recipe's trajectory I/O and metrics need no SciPy spatial."""
    seen = _seen(_SCRIPT_LIGHT, tmp_path)
    assert seen["eval"] == []
    assert "torch" in seen["vo"] and "scipy.spatial" not in seen["vo"]
    assert (tmp_path / "runs" / "vo" / "trajectory.txt").is_file()
