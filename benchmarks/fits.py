"""Spread of the training tests' fit ratios over seeds and thread counts.

    python benchmarks/fits.py                         # seeds 0-3, 1 and 2 threads
    python benchmarks/fits.py --seeds 0 1 --threads 1

The tests in ``tests/training/test_modules.py`` check that short optimisations of the tiny modules fit
(error k-times lower at the end). Those ratios are deterministic on one machine but move with the CPU's
floating-point kernels, so a bound near the measured value passes on one CPU and fails on another. This
benchmark runs the same procedures (``tests/training/fits.py``) over seeds (model init and, for the
reachable target, the teacher's injection) and thread counts (which change reduction orders, as another
CPU's kernels do), and prints each ratio's minimum beside the test's bound. A bound is sound when the
minimum stays well above it. Writes ``benchmarks/results/fits.json`` (or ``--out``).

Measured 2026-12-25 (2-core x86-64 AMD EPYC VM, torch 2.13.0 CPU; seeds 0-3 x 1 and 2 threads = 8 runs;
ratio = first / best-of-last-10):

    | fit                        |  min | median |   max | test bound | margin (min / bound) |
    |----------------------------|-----:|-------:|------:|-----------:|---------------------:|
    | back-end, reachable target | 2.89 |   7.19 | 11.78 |        1.5 |                1.93x |
    | back-end, real target      | 1.39 |   2.98 |  3.67 |       1.05 |                1.32x |
    | ... its depth term         | 2.25 |   3.24 |  4.19 |        1.5 |                1.50x |
    | front-end, one batch       | 11.35 | 16.27 | 16.82 |        5.0 |                2.27x |
    | scale head, one batch      | 8.31 |  10.86 | 15.52 |        4.0 |                2.08x |

The reachable-target fit's later fifths averaged at most 0.66x its first fifth (the test's ``steady``
needs < 1). The same seed moves a lot with the thread count alone (reachable target, seed 0: 5.7x at 1
thread, 11.6x at 2; seed 1: 5.0x and 2.9x), which is why the bounds are far below the medians. An earlier
machine gave 6.4-9.3x for the reachable target at 1 thread; the bounds of that time (3.0, 2.0, 2.0, 5.0,
5.0) and a "window means fall monotonically" criterion failed on this one (a 35 % bump in the fourth fifth
of a fit that ended 4.4x lower; the real-target fit 1.39x against a bound of 2.0 with one seed).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT)]

# the tests' bounds (ratio first / best-of-last-10), kept in step with tests/training/test_modules.py
BOUNDS = {"backend_reachable": 1.5, "backend_real": 1.05, "backend_real_depth": 1.5, "frontend": 5.0,
          "scale_head": 4.0}  # fmt: skip
# the reachable-target fit's later fifths stay below this fraction of its first (the tests' ``steady``)
WORST_LATER_WINDOW = 1.0


def measure(seed: int, shards: dict) -> dict:
    from training import fits
    from training.tiny import load_batch

    fitted = fits.fitted_frontend(shards["val"], seed)
    reach_h = fits.backend_on_reachable_target(fitted, shards["train"], 5 + seed)
    reach = [fits.supervision_error(h) for h in reach_h]
    real_h = fits.backend_on_real_target(fitted, shards["train"])
    real = [fits.supervision_error(h) for h in real_h]
    batch = load_batch(shards["train"])
    front = [fits.supervision_error(h) for h in fits.frontend_on_one_batch(batch, seed)]
    scale = [h["loss"] for h in fits.scale_head_on_one_batch(batch, seed)]
    worst_later = {
        name: fits.worst_later_window(v)
        for name, v in {"backend_reachable": reach, "backend_real": real, "frontend": front}.items()
    }
    return {
        "backend_reachable": fits.fit_ratio(reach),
        "backend_real": fits.fit_ratio(real),
        "backend_real_depth": fits.fit_ratio([h["depth_reg"] for h in real_h]),
        "frontend": fits.fit_ratio(front),
        "scale_head": fits.fit_ratio(scale),
        "worst_later_window": worst_later,
        "curves": {"backend_reachable": reach, "backend_real": real},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "fits.json")
    args = ap.parse_args()

    from training.tiny import write_shards

    root = Path(tempfile.mkdtemp(prefix="amb3r_fits_"))
    shards = {"train": write_shards(root / "train", 4, 0), "val": write_shards(root / "val", 2, 1)}
    rows = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        for seed in args.seeds:
            torch.manual_seed(0)
            t0 = time.perf_counter()
            row = {"threads": threads, "seed": seed, **measure(seed, shards)}
            row["seconds"] = time.perf_counter() - t0
            rows.append(row)
            print(json.dumps(row), flush=True)

    names = list(BOUNDS)
    print(f"\n{'ratio':<20}{'min':>8}{'median':>8}{'max':>8}{'bound':>8}{'min/bound':>10}")
    summary = {}
    for name in names:
        v = sorted(r[name] for r in rows)
        summary[name] = {"min": v[0], "median": v[len(v) // 2], "max": v[-1], "bound": BOUNDS[name]}
        b = BOUNDS[name]
        print(f"{name:<20}{v[0]:8.2f}{v[len(v) // 2]:8.2f}{v[-1]:8.2f}{b:8.1f}{v[0] / b:10.2f}")
    worst = {k: max(r["worst_later_window"][k] for r in rows) for k in rows[0]["worst_later_window"]}
    print(f"highest later fifth / first fifth over the runs (the test needs < {WORST_LATER_WINDOW} for "
          f"backend_reachable): " + ", ".join(f"{k} {v:.2f}" for k, v in worst.items()))  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    doc = {"rows": rows, "summary": summary, "worst_later_window": worst}
    args.out.write_text(json.dumps(doc, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
