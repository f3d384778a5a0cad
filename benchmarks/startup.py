"""Start-up of the console scripts: ``--help`` and a tiny oracle run, wall time per process.

    python benchmarks/startup.py                          # this tree, 3 repeats
    python benchmarks/startup.py --baseline /path/to/other/checkout   # + that tree, interleaved

Each command runs as a fresh ``python -m amb3r.cli.<name>`` with ``PYTHONPATH=<tree>/src:<tree>``;
the median of ``--repeats`` is reported, in wall seconds and in CPU seconds of the process (user + system;
on a shared, loaded machine the CPU time is what the command costs, the wall time also holds the wait
for a core). ``python -c "import torch"`` is measured beside them as the
floor a recipe that runs torch cannot go below. The tiny input is a 12-frame 32x24 synthetic TUM folder.
With ``--baseline`` the two trees run alternately (same load), and the ratio is baseline / ours (> 1:
ours starts faster). JSON to ``benchmarks/results/startup.json`` (git-ignored) or ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def _commands(seq: Path, gt: Path, out: Path) -> dict[str, list[str]]:
    tiny = [f"input={seq}", "model=oracle", "progress=false"]
    return {
        "import torch (floor)": ["-c", "import torch"],
        "vo --help": ["-m", "amb3r.cli.vo", "--help"],
        "sfm --help": ["-m", "amb3r.cli.sfm", "--help"],
        "reconstruct --help": ["-m", "amb3r.cli.reconstruct", "--help"],
        "eval --help": ["-m", "amb3r.cli.eval", "--help"],
        "train --help": ["-m", "amb3r.cli.train", "--help"],
        "vo tiny oracle": ["-m", "amb3r.cli.vo", *tiny, f"hydra.run.dir={out}/vo"],
        "sfm tiny oracle": ["-m", "amb3r.cli.sfm", *tiny, f"hydra.run.dir={out}/sfm"],
        "reconstruct tiny oracle": ["-m", "amb3r.cli.reconstruct", *tiny, f"hydra.run.dir={out}/rec"],
        "eval mode=ate": ["-m", "amb3r.cli.eval", "mode=ate", f"est={gt}", f"gt={gt}",
                          f"hydra.run.dir={out}/eval"],
    }


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _time(tree: Path, args: list[str]) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of one fresh process."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree / "src"), str(tree)]), OMP_NUM_THREADS="1")
    # Python's default: bytecode cached in __pycache__ (a sandbox may set PYTHONDONTWRITEBYTECODE, which
    # recompiles every project module on every start: ~0.1 s here); an untimed first run writes it
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    c0, t0 = _children_cpu_s(), time.perf_counter()
    proc = subprocess.run([sys.executable, *args], cwd=tree, env=env, capture_output=True, text=True)
    dt, cpu = time.perf_counter() - t0, _children_cpu_s() - c0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed in {tree}:\n{proc.stderr[-2000:]}")
    return dt, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", type=Path, default=None, help="another checkout to compare with")
    ap.add_argument("--out", type=Path, default=HERE / "benchmarks" / "results" / "startup.json")
    a = ap.parse_args()
    sys.path[:0] = [str(HERE / "src"), str(HERE)]
    from data_prep.synthetic.generate import build_sequence, write_sequence

    with tempfile.TemporaryDirectory() as tmp:
        seq = Path(tmp) / "seq"
        write_sequence(build_sequence("orbit", 12, 0, 32, 24), seq)
        cmds = _commands(seq, seq / "groundtruth.txt", Path(tmp) / "runs")
        trees = {"ours": HERE, **({"baseline": a.baseline.resolve()} if a.baseline else {})}
        times: dict[str, dict[str, list[tuple[float, float]]]] = {k: {n: [] for n in cmds} for k in trees}
        for args in cmds.values():  # untimed: writes the bytecode cache, warms the page cache
            for tree in trees.values():
                _time(tree, args)
        for _ in range(a.repeats):
            for name, args in cmds.items():
                for label, tree in trees.items():  # alternate: both see the same load
                    times[label][name].append(_time(tree, args))
    rows = []
    head = f"{'command':<26}{'ours s':>9}{'ours CPU s':>12}"
    print(head + (f"{'baseline s':>12}{'base CPU s':>12}{'CPU ratio':>10}" if a.baseline else ""))
    for name in cmds:
        ours = statistics.median(t[0] for t in times["ours"][name])
        ours_cpu = statistics.median(t[1] for t in times["ours"][name])
        row = {"command": name, "ours_s": round(ours, 3), "ours_cpu_s": round(ours_cpu, 3)}
        line = f"{name:<26}{ours:>9.2f}{ours_cpu:>12.2f}"
        if a.baseline:
            base = statistics.median(t[0] for t in times["baseline"][name])
            base_cpu = statistics.median(t[1] for t in times["baseline"][name])
            row.update(baseline_s=round(base, 3), baseline_cpu_s=round(base_cpu, 3),
                       ratio=round(base / ours, 2), cpu_ratio=round(base_cpu / ours_cpu, 2))  # fmt: skip
            line += f"{base:>12.2f}{base_cpu:>12.2f}{base_cpu / ours_cpu:>10.2f}"
        rows.append(row)
        print(line)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"rows": rows, "repeats": a.repeats, "python": platform.python_version(),
                                 "load_avg": os.getloadavg()}, indent=2) + "\n")


if __name__ == "__main__":
    main()
