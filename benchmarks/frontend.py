"""Front-end throughput and peak memory against the number of frames S.

    python benchmarks/frontend.py          # tiny config on the CPU (+ VGGT-1B when CUDA exists)
    python benchmarks/frontend.py --frames 1 4 8 --repeats 5 --out /tmp/frontend.json

* ``vggt_tiny``: ``conf/model/frontend/vggt_tiny.yaml`` at 56 x 70 (H x W), float32 on the CPU
  (random weights; the cost does not depend on their values). Peak memory is the rise of the process's
  peak RSS during the forward passes, each S measured in a fresh process so that the high-water marks
  do not mix.
* ``vggt_1b``: ``conf/model/frontend/vggt_1b.yaml`` at 518 x 392 (W x H), bf16 autocast for the aggregator
  and fp32 heads (as the reference), on CUDA; peak memory is ``torch.cuda.max_memory_allocated`` (weights
  included). Pass ``--checkpoint`` to time the real weights (the timing does not depend on them).

Prints a table and writes JSON to ``benchmarks/results/frontend.json`` (git-ignored) or ``--out``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from amb3r.utils.runtime import peak_rss_mb

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf" / "model" / "frontend"
SIZES = {"vggt_tiny": (56, 70), "vggt_1b": (392, 518)}  # (H, W)


def build(name: str, device: str, checkpoint: str | None = None) -> torch.nn.Module:
    from hydra.utils import instantiate

    cfg = OmegaConf.load(CONF / f"{name}.yaml")
    cfg.checkpoint = None
    with torch.device(device):
        model = instantiate(cfg)
    if checkpoint:
        from amb3r.models.vggt.model import load_vggt_weights

        load_vggt_weights(model, checkpoint)
    return model.eval()


def time_forward(
    model: torch.nn.Module, frames: int, size: tuple[int, int], device: str, repeats: int
) -> list[float]:
    images = torch.rand(1, frames, 3, *size, device=device)
    times = []
    with torch.inference_mode():
        for i in range(repeats + 1):  # the first call warms up (allocations, kernels)
            if device == "cuda":
                torch.cuda.synchronize()
            t0 = time.perf_counter()
            model(images)
            if device == "cuda":
                torch.cuda.synchronize()
            if i:
                times.append(time.perf_counter() - t0)
    return times


def child(name: str, frames: int, repeats: int, threads: int) -> dict:
    """One CPU measurement in this (fresh) process."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build(name, "cpu")
    base = peak_rss_mb()
    times = time_forward(model, frames, SIZES[name], "cpu", repeats)
    return {"rss_before_mib": base, "peak_rss_mib": peak_rss_mb(), "times_s": times}


def run_cpu(name: str, frames_list: list[int], repeats: int, threads: int) -> list[dict]:
    rows = []
    for frames in frames_list:
        cmd = [
            sys.executable,
            __file__,
            "--_child",
            name,
            str(frames),
            "--repeats",
            str(repeats),
            "--threads",
            str(threads),
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode:
            sys.exit(f"benchmark child for S={frames} failed:\n{proc.stderr}")
        m = json.loads(proc.stdout.strip().splitlines()[-1])
        median = statistics.median(m["times_s"])
        rows.append(
            {
                "model": name,
                "device": "cpu",
                "dtype": "float32",
                "frames": frames,
                "height": SIZES[name][0],
                "width": SIZES[name][1],
                "seconds": median,
                "frames_per_s": frames / median,
                "peak_mem_mib": m["peak_rss_mib"] - m["rss_before_mib"],
                "peak_mem_kind": "peak RSS rise during forward",
                "repeats": repeats,
            }
        )
    return rows


def run_cuda(name: str, frames_list: list[int], repeats: int, checkpoint: str | None) -> list[dict]:
    torch.manual_seed(0)
    model = build(name, "cuda", checkpoint)
    rows = []
    for frames in frames_list:
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()
        try:
            times = time_forward(model, frames, SIZES[name], "cuda", repeats)
        except torch.cuda.OutOfMemoryError:
            rows.append({"model": name, "device": "cuda", "frames": frames, "error": "out of memory"})
            continue
        median = statistics.median(times)
        rows.append(
            {
                "model": name,
                "device": "cuda",
                "dtype": "bf16 aggregator / fp32 heads",
                "frames": frames,
                "height": SIZES[name][0],
                "width": SIZES[name][1],
                "seconds": median,
                "frames_per_s": frames / median,
                "peak_mem_mib": torch.cuda.max_memory_allocated() / 2**20,
                "peak_mem_kind": "torch.cuda.max_memory_allocated (weights included)",
                "repeats": repeats,
            }
        )
    return rows


def table(rows: list[dict]) -> str:
    head = (
        f"{'model':<9} {'device':<6} {'H x W':<9} {'S':>3} {'s/forward':>10} {'frames/s':>9} {'peak MiB':>9}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        if "error" in r:
            lines.append(f"{r['model']:<9} {r['device']:<6} {'':<9} {r['frames']:>3}  {r['error']}")
            continue
        hw = f"{r['height']}x{r['width']}"
        lines.append(
            f"{r['model']:<9} {r['device']:<6} {hw:<9} {r['frames']:>3} {r['seconds']:>10.4f} "
            f"{r['frames_per_s']:>9.1f} {r['peak_mem_mib']:>9.1f}"
        )
    return "\n".join(lines)


GEMM_OPS = ("aten::addmm", "aten::mm", "aten::bmm", "aten::mkldnn_convolution", "aten::convolution")
ATTN_OPS = ("aten::_scaled_dot_product_flash_attention_for_cpu",)


def profile_1b_cpu(frames: int, size: int, threads: int, top: int) -> dict:
    """VGGT-1B forward (float32) on the CPU under ``torch.profiler``: the share of the time spent in
    dense products (Linear / conv GEMMs) and in attention, i.e. the part no re-layout can shorten."""
    from torch.profiler import ProfilerActivity, profile

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build("vggt_1b", "cpu")
    images = torch.rand(1, frames, 3, size, size)
    with torch.inference_mode():
        t0 = time.perf_counter()
        model(images)  # warm-up
        warm = time.perf_counter() - t0
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            t0 = time.perf_counter()
            model(images)
            seconds = time.perf_counter() - t0
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    share = {
        "gemm": sum(e.self_cpu_time_total for e in events if e.key in GEMM_OPS) / total,
        "attention": sum(e.self_cpu_time_total for e in events if e.key in ATTN_OPS) / total,
    }
    rows = sorted(events, key=lambda e: e.self_cpu_time_total, reverse=True)[:top]
    ops = [{"op": e.key, "self_s": e.self_cpu_time_total / 1e6, "share": e.self_cpu_time_total / total,
            "calls": e.count} for e in rows]  # fmt: skip
    return {"frames": frames, "size": size, "threads": threads, "seconds": seconds, "warmup_s": warm,
            "share": share, "top_ops": ops, "peak_rss_mib": peak_rss_mb(),
            "roofline": roofline_1b(model, images, seconds, share["gemm"], threads)}  # fmt: skip


def gemm_peak(threads: int, repeats: int = 5) -> float:
    """The CPU's attainable fp32 GEMM rate (FLOP/s): the best of ``repeats`` square products of 1024,
    2048 and 4096 (MKL's best case)."""
    torch.set_num_threads(threads)
    best = 0.0
    for n in (1024, 2048, 4096):
        a, b = torch.rand(n, n), torch.rand(n, n)
        out = torch.empty(n, n)
        for _ in range(repeats + 1):  # the first call warms up
            t0 = time.perf_counter()
            torch.mm(a, b, out=out)
            best = max(best, 2 * n**3 / (time.perf_counter() - t0))
    return best


def roofline_1b(model: torch.nn.Module, images: torch.Tensor, seconds: float, product_share: float,
                threads: int) -> dict:  # fmt: skip
    """How fast the forward could be if every dense product (Linear, conv, attention's two products)
    ran at the square-GEMM peak and everything else took no time at all: the floor that no re-layout
    of the same arithmetic can pass. FLOPs are counted with ``torch.utils.flop_counter``."""
    from torch.utils.flop_counter import FlopCounterMode

    # no_grad, not inference_mode: the counter's module hooks need autograd-capable tensors
    model.requires_grad_(False)
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(images)
    by_op: dict[str, int] = {}
    for op, n in counter.get_flop_counts()["Global"].items():
        by_op[str(op).split(".")[1] if "." in str(op) else str(op)] = int(n)
    flops = sum(by_op.values())
    attention = sum(n for op, n in by_op.items() if "attention" in op)
    products_s = seconds * product_share
    peak = gemm_peak(threads)
    return {
        "flops": flops,
        "flops_by_op": by_op,
        "gemm_peak_flops_per_s": peak,
        "products_achieved_flops_per_s": (flops - attention) / products_s,
        # every FLOP at the peak and nothing else: the bound no rewrite of the same arithmetic passes
        "floor_products_at_peak_s": flops / peak,
        # the Linear / conv products at the peak, attention and the rest as measured
        "floor_with_rest_s": (flops - attention) / peak + seconds * (1 - product_share),
        "forward_s": seconds,
    }


def bf16_block_check(threads: int, tokens: int, repeats: int) -> dict:
    """One VGGT-1B aggregator block (1024 wide, 16 heads, qk-norm) in float32 and under CPU bf16
    autocast: time and error relative to the float32 output's max |value|."""
    from amb3r.models.vggt.layers import Block

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    block = Block(1024, 16, init_values=0.01, qk_norm=True).eval()
    x = torch.randn(2, tokens, 1024)

    def timed(fn) -> tuple[float, torch.Tensor]:
        ts, y = [], None
        for _ in range(repeats):
            t0 = time.perf_counter()
            y = fn()
            ts.append(time.perf_counter() - t0)
        return statistics.median(ts), y

    with torch.inference_mode():
        t32, y32 = timed(lambda: block(x))

        def bf16() -> torch.Tensor:
            with torch.autocast("cpu", dtype=torch.bfloat16):
                return block(x).float()

        t16, y16 = timed(bf16)
    # relative to the residual branches (the block adds them to x; the output itself is mostly x)
    rel = ((y16 - y32).abs().max() / (y32 - x).abs().max()).item()
    return {"tokens": tokens, "threads": threads, "fp32_s": t32, "bf16_s": t16, "bf16_over_fp32": t16 / t32,
            "bf16_max_rel_err": rel}  # fmt: skip


def _previous_rope_apply(x: torch.Tensor, table) -> torch.Tensor:
    """The RoPE formula before the fused one (per half: rotate-half, products, sum; then concatenate)."""
    from amb3r.models.vggt.layers import RotaryPositionEmbedding2D as Rope

    cos_r, sin_r, cos_c, sin_c = table.get(x.dtype)
    x_row, x_col = x.chunk(2, dim=-1)
    x_row = x_row * cos_r + Rope._rotate_half(x_row) * sin_r
    x_col = x_col * cos_c + Rope._rotate_half(x_col) * sin_c
    return torch.cat((x_row, x_col), dim=-1)


def rope_block_ab(threads: int, frames: int, size: int, repeats: int) -> dict:
    """One VGGT-1B frame block with RoPE on ``frames`` frames of ``size``², the previous RoPE formula
    against the current one, calls alternating in this process; outputs must be bitwise equal."""
    from amb3r.models.vggt.layers import Block, RotaryPositionEmbedding2D

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    block = Block(1024, 16, init_values=0.01, qk_norm=True).eval()
    g = size // 14
    rows, cols = torch.meshgrid(torch.arange(g), torch.arange(g), indexing="ij")
    pos = torch.cat([torch.zeros(5, 2, dtype=torch.long), torch.stack([rows, cols], -1).reshape(-1, 2) + 1])
    table = RotaryPositionEmbedding2D(100.0).table(pos[None], 64)
    x = torch.randn(frames, pos.shape[0], 1024)
    current = RotaryPositionEmbedding2D.apply
    times: dict[str, list[float]] = {"previous": [], "ours": []}
    outs = {}
    with torch.inference_mode():
        for i in range(repeats + 1):
            for name in ("previous", "ours") if i % 2 == 0 else ("ours", "previous"):
                RotaryPositionEmbedding2D.apply = _previous_rope_apply if name == "previous" else current
                t0 = time.perf_counter()
                outs[name] = block(x, rope=table)
                if i:
                    times[name].append(time.perf_counter() - t0)
        RotaryPositionEmbedding2D.apply = current
    med = {k: statistics.median(v) for k, v in times.items()}
    return {"frames": frames, "tokens": pos.shape[0], "threads": threads, "seconds": med,
            "ours_over_previous": med["ours"] / med["previous"],
            "bitwise_equal": bool(torch.equal(outs["ours"], outs["previous"]))}  # fmt: skip


def bf16_1b_cpu(frames: int, size: int, threads: int, repeats: int) -> dict:
    """VGGT-1B on the CPU in float32 against ``autocast_cpu`` (the aggregator under CPU bf16 autocast,
    the heads in float32, as the reference runs it on a GPU), calls alternating on one model. Errors are
    relative to the float32 output: max |d| / max |fp32| per output, and the median per-pixel relative
    depth error. Random weights (the real ones are not on this machine): the error a checkpoint gives
    may differ."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build("vggt_1b", "cpu")
    images = torch.rand(1, frames, 3, size, size)
    times: dict[str, list[float]] = {"fp32": [], "bf16": []}
    outs: dict[str, dict] = {}
    with torch.inference_mode():
        for i in range(repeats + 1):  # the first round warms up
            for name in ("fp32", "bf16") if i % 2 == 0 else ("bf16", "fp32"):
                model.autocast_cpu = name == "bf16"
                t0 = time.perf_counter()
                outs[name] = model(images)
                if i:
                    times[name].append(time.perf_counter() - t0)
    model.autocast_cpu = False
    med = {k: statistics.median(v) for k, v in times.items()}
    err = {}
    for key in ("depth", "world_points", "pose_enc"):
        a, b = outs["fp32"][key].double(), outs["bf16"][key].double()
        err[key] = float((a - b).abs().max() / a.abs().max())
    d32, d16 = outs["fp32"]["depth"].double(), outs["bf16"]["depth"].double()
    err["depth_median_rel"] = float(((d16 - d32).abs() / d32.abs()).median())
    return {"frames": frames, "size": size, "threads": threads, "repeats": repeats, "seconds": med,
            "bf16_over_fp32": med["bf16"] / med["fp32"], "rel_err": err,
            "cpu_bf16": "avx512_bf16" in Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists()
            else None}  # fmt: skip


def _previous_block_forward(self, x: torch.Tensor, rope=None) -> torch.Tensor:
    """The block body before the fused residual (layer scale, then add)."""
    x = x + self.ls1(self.attn(self.norm1(x), rope=rope))
    return x + self.ls2(self.mlp(self.norm2(x)))


def ab_1b_cpu(frames: int, size: int, threads: int, repeats: int) -> dict:
    """VGGT-1B forward (float32, CPU): the previous block / RoPE code against the current one on the same
    model and images, calls alternating in this process after one warm-up call."""
    from amb3r.models.vggt.layers import Block, RotaryPositionEmbedding2D

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build("vggt_1b", "cpu")
    images = torch.rand(1, frames, 3, size, size)
    impl = {"ours": (Block.forward, RotaryPositionEmbedding2D.apply),
            "previous": (_previous_block_forward, _previous_rope_apply)}  # fmt: skip
    times: dict[str, list[float]] = {"previous": [], "ours": []}
    outs = {}
    with torch.inference_mode():
        model(images)  # warm-up
        for i in range(repeats):
            for name in ("previous", "ours") if i % 2 == 0 else ("ours", "previous"):
                Block.forward, RotaryPositionEmbedding2D.apply = impl[name]
                t0 = time.perf_counter()
                outs[name] = model(images)
                times[name].append(time.perf_counter() - t0)
        Block.forward, RotaryPositionEmbedding2D.apply = impl["ours"]
    rel = {}
    for key, ref in outs["previous"].items():
        if isinstance(ref, torch.Tensor) and ref.is_floating_point():
            rel[key] = ((outs["ours"][key] - ref).abs().max() / ref.abs().max().clamp_min(1e-12)).item()
    med = {k: statistics.median(v) for k, v in times.items()}
    return {"frames": frames, "size": size, "threads": threads, "seconds": med,
            "ours_over_previous": med["ours"] / med["previous"], "max_rel_diff": rel,
            "peak_rss_mib": peak_rss_mb()}  # fmt: skip


DEFAULT_OUT = ROOT / "benchmarks" / "results" / "frontend.json"


def write_result(out: Path, name: str, doc: dict) -> Path:
    """Write one mode's JSON to ``out``, or to ``results/frontend_<name>.json`` when ``--out`` was left
    at the tiny-config table's default."""
    if out == DEFAULT_OUT:
        out = out.with_name(f"frontend_{name}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, nargs="+", default=[1, 4, 8, 16, 32])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=torch.get_num_threads(), help="CPU threads")
    ap.add_argument("--no-cpu", action="store_true", help="skip the tiny CPU run")
    ap.add_argument("--no-cuda", action="store_true", help="skip VGGT-1B even when CUDA exists")
    ap.add_argument("--checkpoint", default=None, help="VGGT-1B weights for the CUDA run (optional)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--profile-1b", action="store_true", help="profile VGGT-1B on the CPU and exit")
    ap.add_argument("--rope-ab", action="store_true", help="time one block, previous vs fused RoPE, and exit")
    ap.add_argument("--ab-1b", action="store_true", help="VGGT-1B on the CPU, previous vs current, and exit")
    ap.add_argument("--bf16-1b", action="store_true", help="VGGT-1B on the CPU, fp32 vs bf16, and exit")
    ap.add_argument("--size", type=int, default=224, help="--profile-1b: square image size")
    ap.add_argument("--_child", nargs=2, metavar=("MODEL", "FRAMES"), help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args._child:
        print(json.dumps(child(args._child[0], int(args._child[1]), args.repeats, args.threads)))
        return

    # the single-model modes time 2 frames unless --frames names others
    frames = args.frames[0] if args.frames != ap.get_default("frames") else 2
    if args.ab_1b:
        r = ab_1b_cpu(frames, args.size, args.threads, args.repeats)
        print(
            f"VGGT-1B fp32 CPU, {frames} x {args.size}^2, {args.threads} threads: previous "
            f"{r['seconds']['previous']:.2f} s, ours {r['seconds']['ours']:.2f} s "
            f"(ours / previous {r['ours_over_previous']:.3f}); max rel diff "
            f"{max(r['max_rel_diff'].values()):.1e}"
        )
        write_result(args.out, "ab_1b", r)
        return
    if args.bf16_1b:
        r = bf16_1b_cpu(frames, args.size, args.threads, args.repeats)
        e = r["rel_err"]
        print(
            f"VGGT-1B CPU, {frames} x {args.size}^2, {args.threads} threads: "
            f"fp32 {r['seconds']['fp32']:.2f} s, "
            f"autocast_cpu (bf16 aggregator) {r['seconds']['bf16']:.2f} s ({r['bf16_over_fp32']:.3f}x); "
            f"max rel err depth {e['depth']:.1e}, points {e['world_points']:.1e}, pose {e['pose_enc']:.1e}; "
            f"median per-pixel depth {e['depth_median_rel']:.1e}; avx512_bf16: {r['cpu_bf16']}"
        )
        write_result(args.out, "bf16_1b", {**r, "torch": torch.__version__})
        return
    if args.rope_ab:
        r = rope_block_ab(args.threads, frames, args.size, args.repeats)
        print(
            f"VGGT-1B block, {r['frames']} x {r['tokens']} tokens, {r['threads']} threads: previous RoPE "
            f"{r['seconds']['previous']:.3f} s, fused {r['seconds']['ours']:.3f} s "
            f"(ours / previous {r['ours_over_previous']:.3f}), bitwise equal: {r['bitwise_equal']}"
        )
        write_result(args.out, "rope_ab", r)
        return
    if args.profile_1b:
        prof = profile_1b_cpu(frames, args.size, args.threads, top=12)
        check = bf16_block_check(args.threads, (args.size // 14) ** 2 + 5, args.repeats)
        share = prof["share"]
        print(
            f"VGGT-1B fp32 CPU, {frames}x{args.size}^2, {args.threads} threads: "
            f"{prof['seconds']:.2f} s/forward, GEMM {share['gemm']:.1%}, attention {share['attention']:.1%}"
        )
        for o in prof["top_ops"]:
            print(f"  {o['op']:<50} {o['self_s']:>8.3f} s {o['share']:>6.1%} {o['calls']:>6}")
        roof = prof["roofline"]
        print(
            f"roofline: {roof['flops'] / 1e12:.3f} TFLOP; square-GEMM peak "
            f"{roof['gemm_peak_flops_per_s'] / 1e9:.1f} GFLOP/s; products run at "
            f"{roof['products_achieved_flops_per_s'] / 1e9:.1f} GFLOP/s; floor (all FLOPs at peak, "
            f"nothing else) {roof['floor_products_at_peak_s']:.2f} s = "
            f"{roof['floor_products_at_peak_s'] / prof['seconds']:.3f} of this forward; at peak + the rest "
            f"as measured {roof['floor_with_rest_s']:.2f} s = "
            f"{roof['floor_with_rest_s'] / prof['seconds']:.3f}"
        )
        print(
            f"one block, {check['tokens']} tokens x 2 frames: fp32 {check['fp32_s']:.3f} s, bf16 autocast "
            f"{check['bf16_s']:.3f} s ({check['bf16_over_fp32']:.2f}x), "
            f"max rel err {check['bf16_max_rel_err']:.1e}"
        )
        out = write_result(
            args.out, "profile_1b", {"profile": prof, "bf16_block": check, "torch": torch.__version__}
        )
        print(f"wrote {out}")
        return

    rows: list[dict] = []
    if not args.no_cpu:
        rows += run_cpu("vggt_tiny", args.frames, args.repeats, args.threads)
    if torch.cuda.is_available() and not args.no_cuda:
        rows += run_cuda("vggt_1b", args.frames, args.repeats, args.checkpoint)
    print(table(rows))
    meta = {
        "torch": torch.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpu_threads": args.threads,
        "cuda_device": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"environment": meta, "rows": rows}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
