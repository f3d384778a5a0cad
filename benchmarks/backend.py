"""Back-end stages: time and peak memory of voxelise → serialise → PTv3 → KNN against the number of points.

    python benchmarks/backend.py                          # 50k, 200k, 1M points on the CPU, tiny PTv3
    python benchmarks/backend.py --points 50000 --ptv3 full --channels 1024   # the released PTv3
    python benchmarks/backend.py --device cuda            # GPU numbers (peak = max_memory_allocated)

The scene is synthetic: points on a few planes and a sphere inside [-1, 1]^3 with small noise, in the
front-end's normalised space, voxel size 0.01 (as the released model). Each stage is timed alone
(median of ``--repeats``), and next to it a naive baseline measured in the same run:

* voxelise: ``torch.unique`` + a Python loop over the voxels for the means;
* KNN: ``torch.cdist`` + ``topk`` on the full distance matrix (skipped when N·V > 2**28 elements).

Ratios are baseline / ours (> 1: ours is faster). CPU peak memory is the rise of the process's peak RSS
(high-water mark, so later stages only show when they exceed earlier ones). Writes JSON to
``benchmarks/results/backend.json`` (git-ignored) or ``--out``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch

from amb3r.models.backend import PointTransformerV3, knn_interpolate, voxelize
from amb3r.models.backend.serialization import serialize
from amb3r.utils.runtime import peak_rss_mb

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(
    enc_depths=(1, 1, 1, 1, 1), enc_channels=(32, 32, 32, 32, 64), enc_num_head=(2, 2, 2, 2, 4),
    dec_depths=(1, 1, 1, 1), dec_channels=(64, 32, 32, 32), dec_num_head=(2, 2, 2, 2), drop_path=0.0,
)  # fmt: skip


def scene(n: int, channels: int, device: str, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    k = n // 4
    u = torch.rand(n, 2, generator=g) * 2 - 1
    planes = [torch.stack([u[:k, 0], u[:k, 1], torch.full((k,), -1.0)], 1),
              torch.stack([u[k:2 * k, 0], torch.full((k,), 1.0), u[k:2 * k, 1]], 1),
              torch.stack([torch.full((k,), -1.0), u[2 * k:3 * k, 0], u[2 * k:3 * k, 1]], 1)]  # fmt: skip
    d = torch.randn(n - 3 * k, 3, generator=g)
    sphere = 0.5 * d / d.norm(dim=1, keepdim=True)
    pts = torch.cat(planes + [sphere]) + 0.003 * torch.randn(n, 3, generator=g)
    return pts.to(device), torch.randn(n, channels, generator=g).to(device)


def naive_voxelize(pts: torch.Tensor, feats: torch.Tensor, voxel: float) -> torch.Tensor:
    idx = torch.floor((pts - pts.amin(0)) / voxel).long()
    _, inverse = torch.unique(idx, dim=0, return_inverse=True)
    order = torch.argsort(inverse)
    counts = torch.bincount(inverse).tolist()
    out, start = [], 0
    for c in counts:  # the Python-loop scatter
        out.append(feats[order[start : start + c]].mean(0))
        start += c
    return torch.stack(out)


def naive_knn(query: torch.Tensor, ref: torch.Tensor, feat: torch.Tensor, k: int) -> torch.Tensor:
    d, i = torch.topk(torch.cdist(query, ref).square(), k, dim=1, largest=False)
    w = 1.0 / (d + 1e-8)
    return (feat[i] * (w / w.sum(1, keepdim=True)).unsqueeze(-1)).sum(1)


def measure(fn: Callable[[], object], device: str, repeats: int) -> dict:
    def sync() -> None:
        if device == "cuda":
            torch.cuda.synchronize()

    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    rss0 = peak_rss_mb()
    times = []
    for _ in range(repeats):
        sync()
        t = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t)
    if device == "cuda":
        peak = torch.cuda.max_memory_allocated() / 2**20
    else:
        peak = peak_rss_mb() - rss0
    return {"seconds": statistics.median(times), "peak_mib": round(peak, 1)}


def run(n: int, args: argparse.Namespace) -> dict:
    dev = args.device
    pts, feats = scene(n, args.channels, dev)
    batch = torch.zeros(n, dtype=torch.long, device=dev)
    bbox = torch.stack([pts.amin(0), pts.amax(0)]).unsqueeze(0)
    vfeat, vidx = voxelize(pts, feats, batch, args.voxel_size, bbox)
    coord = args.voxel_size * vidx[:, 1:].float() + bbox[0, 0]
    cfg = {} if args.ptv3 == "full" else TINY
    torch.manual_seed(0)
    ptv3 = PointTransformerV3(in_channels=args.channels, **cfg, attn_impl=args.attn_impl).to(dev).eval()
    data = {"feat": vfeat, "grid_coord": vidx[:, 1:], "coord": coord, "batch": vidx[:, 0]}
    with torch.no_grad():
        out_feat = ptv3(data)
    r: dict = {"points": n, "voxels": int(vidx.shape[0])}
    with torch.no_grad():
        r["voxelise"] = measure(lambda: voxelize(pts, feats, batch, args.voxel_size, bbox), dev, args.repeats)
        r["serialise"] = measure(lambda: serialize(vidx[:, 1:], vidx[:, 0]), dev, args.repeats)
        r["ptv3"] = measure(lambda: ptv3(data), dev, args.repeats)
        r["knn"] = measure(
            lambda: knn_interpolate(pts[None], coord, out_feat, vidx[:, 0], k=16, chunk_size=50_000),
            dev,
            args.repeats,
        )
        if n <= args.naive_voxel_max:
            r["naive_voxelise"] = measure(lambda: naive_voxelize(pts, feats, args.voxel_size), dev, 1)
            r["voxelise_ratio"] = r["naive_voxelise"]["seconds"] / r["voxelise"]["seconds"]
        if n * vidx.shape[0] <= 2**28:
            r["naive_knn"] = measure(lambda: naive_knn(pts, coord, out_feat, 16), dev, 1)
            r["knn_ratio"] = r["naive_knn"]["seconds"] / r["knn"]["seconds"]
    return r


# -- the released back-end call, stage by stage, against a git revision of this code in the same run ------

OFFICIAL_4F_1T = {  # recorded per-stage medians of the official code, 4 frames 392x518, 1 thread (issue #19)
    "aligner": 0.53, "resize": 0.06, "voxelise": 0.1, "PTv3": 14.8, "  sparse conv": 5.5,
    "  attention": 3.3, "  MLP": 4.75, "  pooling": 0.3, "  other": 1.0, "KNN interpolation": 5.4,
    "  KNN search": 4.1, "DownBlock": 8.2, "zero conv": 0.2, "total": 29.4,
}  # fmt: skip
STAGES = list(OFFICIAL_4F_1T)
# the previous implementation / the official code, measured side by side (issue #19)
PREVIOUS_OVER_OFFICIAL = 1.28


def released_inputs(frames: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """enc (1, S, P', 1024), dec (1, S, P', 2048), world_points (1, S, 392, 518, 3) of a synthetic room.

    Each frame sees a wavy back wall, a floor and a side wall from a camera shifted along x, in the
    front-end's normalised space (≈ unit depth): neighbouring frames overlap as a real sequence does.
    """
    g = torch.Generator().manual_seed(seed)
    H, W, p = 392, 518, 14
    v, u = torch.meshgrid(torch.linspace(-0.75, 0.75, H), torch.linspace(-1, 1, W), indexing="ij")
    maps = []
    for s in range(frames):
        t = 0.15 * s
        depth = 1.2 + 0.1 * torch.sin(3 * u + t) * torch.cos(2 * v)
        depth = torch.where(v > 0.4, 0.4 * 1.2 / v.clamp_min(0.4), depth)  # floor
        depth = torch.where(u < -0.7, 0.7 * 1.2 / (-u).clamp_min(0.7), depth)  # side wall
        xyz = torch.stack([u * depth + t, v * depth, depth], dim=-1)
        maps.append(xyz + 0.002 * torch.randn(H, W, 3, generator=g))
    world = torch.stack(maps)[None]
    P = (H // p) * (W // p)
    enc = torch.randn(1, frames, P, 1024, generator=g)
    dec = torch.randn(1, frames, P, 2048, generator=g)
    return enc, dec, world


class _Clock:
    """Accumulates wall time per stage name through wrapped callables (stages may nest)."""

    def __init__(self) -> None:
        self.t: dict[str, float] = {}
        self.rss: dict[str, float] = {}

    def wrap(self, name: str, fn: Callable) -> Callable:
        def timed(*a, **kw):
            r0 = peak_rss_mb()
            t0 = time.perf_counter()
            out = fn(*a, **kw)
            self.t[name] = self.t.get(name, 0.0) + time.perf_counter() - t0
            rise = peak_rss_mb() - r0
            self.rss[name] = max(self.rss.get(name, 0.0), rise)
            return out

        return timed


def _instrument(pkg: str, be: torch.nn.Module, clock: _Clock) -> None:
    """Wrap the stages of ``be`` (built from package ``pkg``) and the module-level functions of ``pkg``
    that the back-end looks up at call time."""
    bmod = importlib.import_module(f"{pkg}.models.backend.backend")
    pmod = importlib.import_module(f"{pkg}.models.backend.ptv3")
    smod = importlib.import_module(f"{pkg}.models.backend.sparse_conv")
    vmod = importlib.import_module(f"{pkg}.models.backend.voxel")
    be.aligner.forward = clock.wrap("aligner", be.aligner.forward)
    bmod.resize_grid = clock.wrap("resize", bmod.resize_grid)
    be.voxel_data = clock.wrap("voxelise", be.voxel_data)
    be.point_transformer.forward = clock.wrap("PTv3", be.point_transformer.forward)
    bmod.knn_interpolate = clock.wrap("KNN interpolation", bmod.knn_interpolate)
    vmod.knn_points = clock.wrap("  KNN search", vmod.knn_points)
    be.downsample.forward = clock.wrap("DownBlock", be.downsample.forward)
    be.zero_conv.forward = clock.wrap("zero conv", be.zero_conv.forward)
    for name, classes in {
        "  sparse conv": (smod.SubMConv3d,),
        "  attention": (pmod.SerializedAttention,),
        "  MLP": (pmod.MLP,),
        "  pooling": (pmod.SerializedPooling, pmod.SerializedUnpooling),
    }.items():
        for m in be.point_transformer.modules():
            if isinstance(m, classes):
                m.forward = clock.wrap(name, m.forward)


PTV3_PARTS = ("  sparse conv", "  attention", "  MLP", "  pooling")
CPU_KEYS = ("user_s", "sys_s", "minor_faults")  # per call, from getrusage


def released_worker(frames: int, threads: int, repeats: int) -> dict:
    """Both implementations in this process, on the same seeded weights and inputs: one call of each
    first (ours, then previous: the peak-RSS rise of each), then ``repeats`` calls of each, alternating
    (previous, ours, ours, previous, ...) so that the load of a shared machine hits both alike."""
    import amb3r_prev.models.backend as prev_pkg

    import amb3r.models.backend as ours_pkg

    torch.set_num_threads(threads)
    models = {}
    for name, pkg in (("ours", ours_pkg), ("previous", prev_pkg)):
        torch.manual_seed(0)
        models[name] = pkg.BackEnd().eval()
    ref = models["previous"].state_dict()
    assert all(torch.equal(v, ref[k]) for k, v in models["ours"].state_dict().items()), "weights differ"
    enc, dec, world = released_inputs(frames)
    clocks = {name: _Clock() for name in models}
    _instrument("amb3r", models["ours"], clocks["ours"])
    _instrument("amb3r_prev", models["previous"], clocks["previous"])
    calls: dict[str, list[dict[str, float]]] = {name: [] for name in models}
    rise: dict[str, float] = {}
    outputs = {}

    def call(name: str) -> None:
        be, clock = models[name], clocks[name]
        clock.t = {}
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        t0 = time.perf_counter()
        fmap = be.voxel_feature_map(enc, dec, world)
        be.pre_injection(fmap, 1)
        clock.t["total"] = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        # the CPU time split: system time is mostly first-touch page faults of fresh large buffers,
        # a count that the host's load does not move (unlike wall time)
        clock.t.update(user_s=r1.ru_utime - r0.ru_utime, sys_s=r1.ru_stime - r0.ru_stime,
                       minor_faults=r1.ru_minflt - r0.ru_minflt)  # fmt: skip
        clock.t["  other"] = clock.t["PTv3"] - sum(clock.t.get(k, 0.0) for k in PTV3_PARTS)
        calls[name].append(dict(clock.t))
        outputs[name] = fmap

    with torch.inference_mode():
        for name in ("ours", "previous"):  # high-water mark: only a rise above ours shows for previous
            r0 = peak_rss_mb()
            call(name)
            rise[name] = peak_rss_mb() - r0
        for i in range(repeats):
            for name in ("previous", "ours") if i % 2 == 0 else ("ours", "previous"):
                call(name)
        voxels = int(
            models["ours"].voxel_data(*_flat_points(models["ours"], enc, dec, world))[0]["feat"].shape[0]
        )
    a, b = outputs["ours"], outputs["previous"]
    timed = {name: c[1:] if len(c) > 1 else c for name, c in calls.items()}  # drop the first (warm-up) call
    return {
        "frames": frames,
        "threads": threads,
        "repeats": repeats,
        "voxels": voxels,
        "max_rel_diff": ((a - b).abs().max() / b.abs().max()).item(),
        "peak_rss_mib": peak_rss_mb(),
        **{
            name: {
                "stages": {k: statistics.median(c.get(k, 0.0) for c in timed[name]) for k in STAGES},
                "cpu": {k: statistics.median(c[k] for c in timed[name]) for k in CPU_KEYS},
                "first_call_rss_rise_mib": rise[name],
                "calls": len(timed[name]),
            }
            for name in models
        },
    }


def _flat_points(be, enc: torch.Tensor, dec: torch.Tensor, world: torch.Tensor) -> tuple:
    pts, feat = be.point_features(enc, dec, world)
    return pts.reshape(1, -1, 3), feat.reshape(1, -1, feat.shape[-1])


def _previous_package(rev: str) -> Path:
    """A directory holding ``amb3r_prev``: the ``amb3r`` package of git revision ``rev``, renamed so that
    both implementations import side by side in one process."""
    dest = Path(tempfile.mkdtemp(prefix=f"amb3r-{rev[:8]}-"))
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "src/amb3r"], capture_output=True, check=True
    )
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive.stdout, check=True)
    pkg = dest / "amb3r_prev"
    (dest / "src" / "amb3r").rename(pkg)
    for f in pkg.rglob("*.py"):
        text = f.read_text()
        text = re.sub(r"\bfrom amb3r\b", "from amb3r_prev", text)
        f.write_text(re.sub(r"\bimport amb3r\b", "import amb3r_prev", text))
    return dest


def released(args: argparse.Namespace) -> None:
    """Ours (a snapshot of this tree) against ``--baseline-rev`` (the previous implementation), both in
    one fresh process per (frames, threads); the official column is the recorded medians."""
    prev = _previous_package(args.baseline_rev)
    ours = Path(tempfile.mkdtemp(prefix="amb3r-ours-")) / "src"
    shutil.copytree(ROOT / "src", ours, ignore=shutil.ignore_patterns("__pycache__"))  # edits mid-run
    results = []
    for frames in args.frames:
        for threads in args.threads:
            env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ours), str(prev), str(ROOT)]),
                   "OMP_NUM_THREADS": str(threads)}  # fmt: skip
            cmd = [
                sys.executable,
                __file__,
                "--_released_worker",
                str(frames),
                str(threads),
                str(args.repeats),
            ]
            if args.taskset and shutil.which("taskset"):
                cmd = ["taskset", "-c", ",".join(str(c) for c in range(threads)), *cmd]
            proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
            if proc.returncode:
                sys.exit(f"released worker (S={frames}, threads={threads}) failed:\n{proc.stderr[-4000:]}")
            row = json.loads(proc.stdout.strip().splitlines()[-1])
            results.append(row)
            print(released_table(row), flush=True)
            meta = {
                "torch": torch.__version__,
                "baseline_rev": args.baseline_rev,
                "repeats": args.repeats,
                "taskset": args.taskset,
                "load_avg": os.getloadavg(),
                "machine": platform.processor() or platform.machine(),
                "official": "recorded per-stage medians (issue #19), 4 frames 392x518, 1 thread",
            }
            args.out.parent.mkdir(parents=True, exist_ok=True)
            doc = {"meta": meta, "official_4f_1t": OFFICIAL_4F_1T, "results": results}
            args.out.write_text(json.dumps(doc, indent=1))
    print(f"wrote {args.out}")


def released_table(row: dict) -> str:
    off = row["frames"] == 4 and row["threads"] == 1
    head = (
        f"S={row['frames']} threads={row['threads']} voxels={row['voxels']}  (seconds, medians of "
        f"{row['ours']['calls']} interleaved calls; official = recorded, 4 frames / 1 thread)"
    )
    cols = f"{'stage':<20} {'official':>9} {'previous':>9} {'ours':>9} {'prev/ours':>9} {'ours/off':>9}"
    lines = [head, cols, "-" * len(cols)]
    for k in STAGES:
        b, o = row["previous"]["stages"][k], row["ours"]["stages"][k]
        of = OFFICIAL_4F_1T[k] if off else float("nan")
        lines.append(f"{k:<20} {of:>9.2f} {b:>9.3f} {o:>9.3f} {b / max(o, 1e-9):>9.2f} {o / of:>9.2f}")
    pb, po = row["previous"], row["ours"]
    ratio = po["stages"]["total"] / pb["stages"]["total"]
    lines.append(
        f"peak RSS {row['peak_rss_mib']:.0f} MiB (both models); first-call rise: ours "
        f"{po['first_call_rss_rise_mib']:.0f} MiB, previous +{pb['first_call_rss_rise_mib']:.0f} MiB above "
        f"it; max |ours - previous| / max|previous| = {row['max_rel_diff']:.2e}"
    )
    if "cpu" in po and "cpu" in pb:  # rows written before the CPU split was recorded have none
        lines.append(
            "per call: "
            + "; ".join(
                f"{n} user {r['cpu']['user_s']:.2f} s, sys {r['cpu']['sys_s']:.2f} s, "
                f"{r['cpu']['minor_faults'] / 1e3:.0f}k minor page faults"
                for n, r in (("previous", pb), ("ours", po))
            )
        )
    lines.append(
        f"ours / previous (same run) = {ratio:.3f}; x {PREVIOUS_OVER_OFFICIAL} (previous / official, "
        f"issue #19) = {ratio * PREVIOUS_OVER_OFFICIAL:.3f} of the official time"
    )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--points", type=int, nargs="+", default=[50_000, 200_000, 1_000_000])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument(
        "--ptv3", choices=["tiny", "full"], default=None, help="default: full on cuda, tiny on cpu"
    )
    parser.add_argument("--channels", type=int, default=None, help="point feature width (default 1024 / 32)")
    parser.add_argument("--voxel-size", type=float, default=0.01)
    parser.add_argument("--attn-impl", default="auto")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--naive-voxel-max", type=int, default=200_000, help="largest N for the loop baseline"
    )
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "backend.json")
    parser.add_argument("--released", action="store_true", help="the released back-end, stage by stage")
    parser.add_argument("--frames", type=int, nargs="+", default=[4, 8], help="--released: frames")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="--released: threads")
    parser.add_argument("--baseline-rev", default="93de224", help="--released: the previous implementation")
    parser.add_argument(
        "--taskset",
        action="store_true",
        help="--released: pin each worker to its first `threads` cores (on a shared, loaded machine "
        "pinning to core 0 only adds contention; single-threaded is set through torch either way)",
    )
    parser.add_argument("--_released_worker", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args._released_worker:
        f, t, r = args._released_worker
        print(json.dumps(released_worker(int(f), int(t), int(r))))
        return
    if args.released:
        if args.out == ROOT / "benchmarks" / "results" / "backend.json":
            args.out = ROOT / "benchmarks" / "results" / "backend_released.json"
        released(args)
        return
    args.ptv3 = args.ptv3 or ("full" if args.device == "cuda" else "tiny")
    args.channels = args.channels or (1024 if args.ptv3 == "full" else 32)
    rows = []
    for n in args.points:
        r = run(n, args)
        rows.append(r)
        ratios = " ".join(f"{k}={r[k]:.1f}x" for k in ("voxelise_ratio", "knn_ratio") if k in r)
        names = ("voxelise", "serialise", "ptv3", "knn")
        stages = " ".join(f"{s}={r[s]['seconds']:.3f}s/{r[s]['peak_mib']}MiB" for s in names)
        print(f"N={n:>8} V={r['voxels']:>8} {stages} {ratios}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "device": args.device,
        "ptv3": args.ptv3,
        "channels": args.channels,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "machine": platform.processor() or platform.machine(),
    }
    args.out.write_text(json.dumps({"meta": meta, "results": rows}, indent=1))


if __name__ == "__main__":
    main()
