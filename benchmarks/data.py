"""Data loading throughput: the full shard pipeline vs reading the same frames as individual files.

    .venv/bin/python benchmarks/data.py [--samples 40] [--views 8] [--width 640] [--height 480] [--json F]

Both paths decode the same frames (RGB + depth), crop/resize to a 518-wide bucket, and build the
normalised ground truth; the shard path adds streaming, shuffling, pose-distance view sampling and the
validity masks (skipped where the writer recorded ``mask_in_depth``). The shard path runs as training
runs it: ``EpochLoader`` at its default worker count (``amb3r.data.stream.DEFAULT_NUM_WORKERS`` worker
processes); beside it the same loader with every sample built in this process (``num_workers=0``), and
the baseline, the individual files read in one process (RGB as PNG, and as JPEG, the converters' and
most datasets' format; depth as 16-bit PNG). The same shards also stored for the paper's buckets
(``fit=paper``, docs/data_format.md): RGB as PNG, as JPEG, and JPEG with ``npy16`` depth. The paths
alternate for ``--rounds`` rounds and each keeps its best, in samples/s (wall) and in samples per
CPU-second of the process and its worker processes (robust to other load on shared cores; parallel
workers do not raise it). Also times each
stage of a sample (decode RGB / depth / mask, crop + resize, colour jitter, ground truth). The shard
reader as it was before its index cache and mask skip is no longer in the code; its numbers, measured
in-process beside the current reader when it was, are printed as recorded (``RECORDED_BASELINE``).
Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from amb3r.data import PAPER_RESOLUTIONS, EpochLoader, ShardTrainingSet, Source  # noqa: E402
from amb3r.data.stream import DEFAULT_NUM_WORKERS  # noqa: E402
from amb3r.data.transforms import crop_resize_to, depth_to_world_points, normalize_gt  # noqa: E402
from amb3r.data.views import complete_ground_truth, float_images  # noqa: E402
from amb3r.io.depth import read_depth_png  # noqa: E402
from amb3r.io.images import read_image, write_image  # noqa: E402
from data_prep.synthetic import build_sequence, write_synthetic_shards  # noqa: E402
from data_prep.synthetic.generate import write_sequence  # noqa: E402

# the shard path before the index cache and the mask skip, measured in the same run as the current one
# (benchmarks/data.py --rounds 2, defaults otherwise; 2 shared cores, 1-min load average 9.5) just before
# that path was deleted: samples per CPU-second and samples/s, with the current reader's (in-process) beside
RECORDED_BASELINE = {
    "date": "2026-12-24",
    "shards_no_cache_samples_per_cpu_s": 3.65,
    "shards_no_cache_samples_per_s": 1.10,
    "shards_samples_per_cpu_s": 4.33,
    "shards_samples_per_s": 1.65,
}


# shards stored for the paper's buckets (fit=paper; 640x480 -> 522x392): (name, RGB, depth format)
FITTED = (
    ("shards_fit", "png", "png16"),
    ("shards_fit_jpg", "jpg", "png16"),
    ("shards_fit_npy", "jpg", "npy16"),
)


def _cpu_s() -> float:
    """CPU seconds of this process and of its finished children (the loader's worker processes)."""
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ch.ru_utime + ch.ru_stime


def _timed(fn, *args) -> tuple[float, float]:
    """(samples/s wall, samples per CPU-second of this process and its workers) of ``fn(*args) -> number
    of samples``."""
    c0, w0 = _cpu_s(), time.perf_counter()
    n = fn(*args)
    return n / (time.perf_counter() - w0), n / (_cpu_s() - c0)


def _files_path(
    seq_dirs: list[Path], n_samples: int, views: int, size: tuple[int, int], seed: int, rgb_dir: str = "rgb"
) -> int:
    """Each sample's frames read from individual files (same processing): RGB from ``rgb_dir`` (PNG in
    ``rgb``, JPEG in ``rgb_jpg``), depth from 16-bit PNG; returns the sample count."""
    rng = np.random.default_rng(seed)
    metas = []
    for d in seq_dirs:
        fx, fy, cx, cy = map(float, (d / "calibration.txt").read_text().split())
        from amb3r.io.trajectory import read_tum

        _, poses = read_tum(d / "groundtruth.txt")
        metas.append((d, np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), poses))
    for _ in range(n_samples):
        d, K, poses = metas[int(rng.integers(len(metas)))]
        idx = rng.choice(len(poses), size=views, replace=False)
        ims, deps, Ks = [], [], []
        for i in idx:
            rgb = read_image(next((d / rgb_dir).glob(f"{i:06d}.*")))
            dep = read_depth_png(d / "depth" / f"{i:06d}.png")
            rgb, dep, _, K2 = crop_resize_to(rgb, dep, None, K, *size)
            ims.append(rgb)
            deps.append(dep)
            Ks.append(K2)
        depth = torch.from_numpy(np.stack(deps))
        Kt, pose_w = torch.from_numpy(np.stack(Ks)), torch.from_numpy(poses[idx])
        pose = torch.linalg.inv(pose_w[0]) @ pose_w
        pose[0] = torch.eye(4, dtype=pose.dtype)  # as build_sample does
        pts = depth_to_world_points(depth, Kt, pose)
        normalize_gt(pose, pts, depth, depth > 0)
        torch.from_numpy(np.stack(ims)).permute(0, 3, 1, 2).float().div(255)
    return n_samples


def _shards_path(
    root: Path, n_samples: int, views: int, size: tuple[int, int], seed: int, workers: int | None = None
) -> int:
    """The training loader as ``ShardDataModule`` runs it: ``EpochLoader`` with its default worker count
    (``workers`` None) or ``workers`` (0: every sample built in this process), images handed over as uint8
    and the ground truth's ingredients, both finished here on the CPU (the module's
    ``on_after_batch_transfer``, which runs on the GPU in a GPU run)."""
    ds = ShardTrainingSet(
        [Source("bench", path=str(root))],
        samples_per_epoch=n_samples,
        batch_size=1,
        views=(views, views),
        resolutions=[size],
        shuffle_buffer=8,
        seed=seed,
        rank=0,
        world_size=1,
        uint8_images=True,
        defer_gt=True,
    )
    loader = EpochLoader(ds) if workers is None else EpochLoader(ds, num_workers=workers)
    n = 0
    for b in loader:
        b["images"] = float_images(b["images"])
        n += complete_ground_truth(b)["images"].shape[0]
    return n


def _files_jpg_path(seq_dirs: list[Path], n_samples: int, views: int, size: tuple, seed: int) -> int:
    return _files_path(seq_dirs, n_samples, views, size, seed, rgb_dir="rgb_jpg")


def _shards_path_one_process(root: Path, n_samples: int, views: int, size: tuple[int, int], seed: int) -> int:
    return _shards_path(root, n_samples, views, size, seed, workers=0)


def _previous_world_points(depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """The unprojection before issue #19 (the baseline of ``ground_truth_previous``): camera points
    stacked into an ``(S, H, W, 3)`` copy, then one ``bmm`` with K = 3."""
    from amb3r.geometry.camera import depth_to_camera_points

    S, H, W = depth.shape
    cam = depth_to_camera_points(depth, K.to(depth.dtype)).reshape(S, H * W, 3)
    R, t = pose[:, :3, :3].to(depth.dtype), pose[:, :3, 3].to(depth.dtype)
    return (torch.bmm(cam, R.transpose(1, 2)) + t[:, None]).reshape(S, H, W, 3)


def _stage_breakdown(root: Path, n_samples: int, views: int, size: tuple[int, int], seed: int) -> dict:
    """Milliseconds per sample spent in each stage of ``build_sample`` (same steps, timed one by one):
    reading + decoding RGB, depth and mask, crop/resize, colour jitter (p = 1, off in the reference
    config), and the ground truth (points in frame 0, normalisation); ``ground_truth_previous`` is the
    same ground truth with the previous unprojection (same values), timed on the same samples."""
    from amb3r.data.shards import iter_shard
    from amb3r.data.transforms import color_jitter
    from amb3r.data.views import sample_views

    chunks = [c for u in sorted(root.glob("*.tar")) for c in iter_shard(str(u))]
    rng = np.random.default_rng(seed)
    t = dict.fromkeys(
        (
            "view_sampling",
            "decode_rgb",
            "decode_depth",
            "decode_mask",
            "crop_resize",
            "color_jitter",
            "ground_truth",
            "ground_truth_previous",
        ),
        0.0,
    )
    for k in range(n_samples):
        c = chunks[k % len(chunks)]
        t0 = time.perf_counter()
        idx = sample_views(c.poses, views, rng)
        t["view_sampling"] += time.perf_counter() - t0
        deps, Ks = [], []
        for i in idx:
            t0 = time.perf_counter()
            rgb = c.rgb(i)
            t1 = time.perf_counter()
            dep = c.depth(i)
            t2 = time.perf_counter()
            m = None if c.meta.get("mask_in_depth") else c.mask(i)  # as build_sample
            t3 = time.perf_counter()
            if m is not None:
                dep = dep * m
            rgb, dep, _, K = crop_resize_to(rgb, dep, None, c.intrinsics[i], *size, "fit" in c.meta)
            t4 = time.perf_counter()
            color_jitter(rgb, rng, 0.5, 0.5, 0.5, 0.1, 1.0, 0.0)
            t5 = time.perf_counter()
            t["decode_rgb"] += t1 - t0
            t["decode_depth"] += t2 - t1
            t["decode_mask"] += t3 - t2
            t["crop_resize"] += t4 - t3
            t["color_jitter"] += t5 - t4
            deps.append(dep)
            Ks.append(K)
        depth = torch.from_numpy(np.stack(deps))
        pose_w = torch.from_numpy(c.poses[idx])
        pose = torch.linalg.inv(pose_w[0]) @ pose_w
        pose[0] = torch.eye(4, dtype=pose.dtype)
        Kt = torch.from_numpy(np.stack(Ks))
        t0 = time.perf_counter()
        normalize_gt(pose, depth_to_world_points(depth, Kt, pose), depth, depth > 0)
        t1 = time.perf_counter()
        normalize_gt(pose, _previous_world_points(depth, Kt, pose), depth, depth > 0)
        t["ground_truth"] += t1 - t0
        t["ground_truth_previous"] += time.perf_counter() - t1
    return {k: 1000 * v / n_samples for k, v in t.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--target", type=int, nargs=2, default=(518, 392), metavar=("W", "H"))
    ap.add_argument("--json", type=Path, default=Path("benchmarks/results/data.json"))
    ap.add_argument("--render-fps-frames", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=4, help="alternating rounds of the paths (best kept)")
    a = ap.parse_args()
    torch.set_num_threads(1)
    size = tuple(a.target)
    results = {"config": vars(a) | {"json": str(a.json)}, "torch_threads": 1,
               "loader_workers": DEFAULT_NUM_WORKERS}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        write_synthetic_shards(
            tmp / "shards",
            scenes=a.scenes,
            seed=0,
            frames=a.frames,
            width=a.width,
            height=a.height,
            chunk=64,
            scenes_per_shard=1,
            workers=1,
            image_format="png",
        )
        results["shard_write_s"] = time.perf_counter() - t0
        # the same scenes stored for the paper's buckets (fit=paper: 640x480 -> 522x392), PNG as above
        # and JPEG (the converters' default)
        for name, fmt, dfmt in FITTED:
            write_synthetic_shards(tmp / name, scenes=a.scenes, seed=0, frames=a.frames, width=a.width,
                                   height=a.height, chunk=64, scenes_per_shard=1, workers=1, image_format=fmt,
                                   fit=PAPER_RESOLUTIONS, depth_format=dfmt)  # fmt: skip
        # the same scenes as TUM-layout folders of individual PNG files
        seqs = []
        from data_prep.synthetic.render import SCENE_TYPES
        from data_prep.synthetic.shards_job import PLAN, scene_seed

        for k in range(a.scenes):
            st = SCENE_TYPES[k % 4]
            traj, stride = PLAN[st]
            spec = build_sequence(traj, a.frames * stride, scene_seed(0, k), a.width, a.height, scene=st)
            spec.poses, spec.timestamps = spec.poses[::stride], spec.timestamps[::stride]
            write_sequence(spec, tmp / f"seq{k}", workers=1)
            (tmp / f"seq{k}" / "rgb_jpg").mkdir()
            for f in sorted((tmp / f"seq{k}" / "rgb").glob("*.png")):  # the converters' JPEG quality
                write_image(tmp / f"seq{k}" / "rgb_jpg" / f"{f.stem}.jpg", read_image(f), 95)
            seqs.append(tmp / f"seq{k}")
        # alternate the paths and keep each one's best round: the cores are shared, so the load changes
        # during a run and a single sequential measurement favours whichever ran in a quiet moment; CPU
        # time of this process as well as wall time, since other work on the cores inflates the wall time
        paths = {"shards": (_shards_path, tmp / "shards"),
                 "shards_1proc": (_shards_path_one_process, tmp / "shards"),
                 **{name: (_shards_path, tmp / name) for name, _, _ in FITTED},
                 "files": (_files_path, seqs), "files_jpg": (_files_jpg_path, seqs)}  # fmt: skip
        rounds: dict = {k: [] for k in paths}
        for _ in range(a.rounds):
            for k, (fn, src) in paths.items():
                rounds[k].append(_timed(fn, src, a.samples, a.views, size, 0))
        for k, rs in rounds.items():
            results[f"{k}_samples_per_s_rounds"] = [r[0] for r in rs]
            results[f"{k}_samples_per_cpu_s_rounds"] = [r[1] for r in rs]
            results[f"{k}_samples_per_s"] = max(r[0] for r in rs)
            results[f"{k}_samples_per_cpu_s"] = max(r[1] for r in rs)
        results["shards_over_files_cpu"] = (
            results["shards_samples_per_cpu_s"] / results["files_samples_per_cpu_s"]
        )
        results["shards_over_files_wall"] = results["shards_samples_per_s"] / results["files_samples_per_s"]
        results["shards_1proc_over_files_cpu"] = (
            results["shards_1proc_samples_per_cpu_s"] / results["files_samples_per_cpu_s"]
        )
        pairs = (("shards_fit", "files"), ("shards_fit_jpg", "files_jpg"), ("shards_fit_npy", "files_jpg"))
        for k, base in pairs:
            for unit, key in (("wall", "samples_per_s"), ("cpu", "samples_per_cpu_s")):
                results[f"{k}_over_{base}_{unit}"] = results[f"{k}_{key}"] / results[f"{base}_{key}"]
        results["stage_ms_per_sample"] = _stage_breakdown(tmp / "shards", a.samples, a.views, size, 0)
        for name, _, _ in FITTED:
            stages = _stage_breakdown(tmp / name, a.samples, a.views, size, 0)
            results[f"stage_ms_per_sample_{name[7:]}"] = stages
    # synthetic generator at 224x168 (render + PNG writing, TUM layout): CPU time of one process (frames per
    # CPU-second, what one core gives) and wall time with 1 and 2 worker processes
    spec = build_sequence("walk", a.render_fps_frames, 0, 224, 168)
    with tempfile.TemporaryDirectory() as tmp:
        c0, w0 = time.process_time(), time.perf_counter()
        write_sequence(spec, Path(tmp) / "w1", workers=1)
        results["generator_frames_per_cpu_s_1proc"] = a.render_fps_frames / (time.process_time() - c0)
        results["generator_fps_wall_1proc"] = a.render_fps_frames / (time.perf_counter() - w0)
        w0 = time.perf_counter()
        write_sequence(spec, Path(tmp) / "w2", workers=2)
        results["generator_fps_wall_2procs"] = a.render_fps_frames / (time.perf_counter() - w0)
    results["load_average_1min"] = os.getloadavg()[0]
    results["recorded_baseline"] = RECORDED_BASELINE
    rows = [
        (
            "pipeline",
            "samples/CPU-s",
            f"wall samples/s; {a.views} views -> {size[0]}x{size[1]} from "
            f"{a.width}x{a.height}, best of {a.rounds} alternating rounds",
        ),
    ]
    for k, label in (
        ("shards", f"shards, {DEFAULT_NUM_WORKERS} workers (default)"),
        ("shards_1proc", "shards, in-process"),
        ("shards_fit", "shards fit=paper, PNG"),
        ("shards_fit_jpg", "shards fit=paper, JPEG"),
        ("shards_fit_npy", "  same, depth npy16"),
        ("files", "individual files, 1 proc"),
        ("files_jpg", "individual JPEG files"),
    ):
        rows.append(
            (label, f"{results[f'{k}_samples_per_cpu_s']:.2f}", f"{results[f'{k}_samples_per_s']:.2f}")
        )
    rb = RECORDED_BASELINE
    rows.append(
        (
            "shards, no cache/mask skip",
            f"{rb['shards_no_cache_samples_per_cpu_s']:.2f}",
            f"{rb['shards_no_cache_samples_per_s']:.2f}  recorded {rb['date']} (in-process reader then: "
            f"{rb['shards_samples_per_cpu_s']:.2f} / {rb['shards_samples_per_s']:.2f})",
        )
    )
    rows += [
        (
            "shards / files",
            f"{results['shards_over_files_cpu']:.3f}x",
            f"{results['shards_over_files_wall']:.3f}x (the loader's default workers vs one process)",
        ),
        ("in-process shards / files", f"{results['shards_1proc_over_files_cpu']:.3f}x", ""),
        ("fit=paper PNG / files", f"{results['shards_fit_over_files_cpu']:.3f}x",
         f"{results['shards_fit_over_files_wall']:.3f}x (both PNG)"),
        ("fit=paper JPEG / JPEG files", f"{results['shards_fit_jpg_over_files_jpg_cpu']:.3f}x",
         f"{results['shards_fit_jpg_over_files_jpg_wall']:.3f}x (both JPEG)"),
        ("  same, depth npy16", f"{results['shards_fit_npy_over_files_jpg_cpu']:.3f}x",
         f"{results['shards_fit_npy_over_files_jpg_wall']:.3f}x (JPEG; the files' depth 16-bit PNG)"),
        (
            "generator 224x168 1 proc",
            f"{results['generator_frames_per_cpu_s_1proc']:.1f} fr/CPU-s",
            f"wall {results['generator_fps_wall_1proc']:.1f} fr/s",
        ),
        (
            "generator 224x168 2 procs",
            f"{results['generator_fps_wall_2procs']:.1f} fr/s",
            f"wall; load average {results['load_average_1min']:.1f} on {os.cpu_count()} cores",
        ),
    ]
    fit, fj, fn = (results[f"stage_ms_per_sample_{n[7:]}"] for n, _, _ in FITTED)
    rows += [(f"  stage: {k}", f"{v:.1f} ms/sample", f"fit=paper: PNG {fit[k]:.1f}, JPEG {fj[k]:.1f}, "
              f"JPEG + npy16 {fn[k]:.1f}") for k, v in results["stage_ms_per_sample"].items()]  # fmt: skip
    for r in rows:
        print(f"{r[0]:<26} {r[1]:>18}  {r[2]}")
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
