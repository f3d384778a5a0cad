"""Winograd F(m×m, 3×3) convolution (Lavin & Gray, 2016) for the DownBlock's stride-1 3×3 convs on the CPU.

A 3×3 conv computes each m×m output tile from an (m+2)×(m+2) input tile with 9·m² multiplications
per channel pair; the Winograd form needs (m+2)² of them: a transform of every input tile
(``Bᵀ d B``), one matrix product per tile position over the channels (``V @ U``, with the filter
transformed once, ``U = G g Gᵀ``), and a transform back (``Aᵀ M A``). F(4×4, 3×3) does 2.25× fewer
multiplications than the direct conv (36 per 16 outputs instead of 144); at 1024 channels the
products dominate, and oneDNN has no Winograd kernel for AVX2 CPUs.

Numbers: on 1024-channel maps the F(4×4) result is within 1e-5 of the float64 conv (relative to the
largest output; oneDNN's direct fp32 conv: 3e-6), F(2×2) within 1e-6 (tests/models/backend). Inference
only: the training step keeps the direct conv (its gradient; cuDNN on the GPU).

Shapes: ``x (N, C, H, W)``, ``weight (K, C, 3, 3)``, padding 1, stride 1, output ``(N, K, H, W)``.
"""

from __future__ import annotations

import torch

# Bᵀ (α×α), G (α×3), Aᵀ (m×α) with α = m + 2, interpolation points 0, ±1 (m = 2) and 0, ±1, ±2, ∞ (m = 4)
TRANSFORMS: dict[int, dict[str, list[list[float]]]] = {
    2: {
        "BT": [[1, 0, -1, 0], [0, 1, 1, 0], [0, -1, 1, 0], [0, 1, 0, -1]],
        "G": [[1, 0, 0], [1 / 2, 1 / 2, 1 / 2], [1 / 2, -1 / 2, 1 / 2], [0, 0, 1]],
        "AT": [[1, 1, 1, 0], [0, 1, -1, -1]],
    },
    4: {
        "BT": [
            [4, 0, -5, 0, 1, 0],
            [0, -4, -4, 1, 1, 0],
            [0, 4, -4, -1, 1, 0],
            [0, -2, -1, 2, 1, 0],
            [0, 2, -1, -2, 1, 0],
            [0, 4, 0, -5, 0, 1],
        ],
        "G": [
            [1 / 4, 0, 0],
            [-1 / 6, -1 / 6, -1 / 6],
            [-1 / 6, 1 / 6, -1 / 6],
            [1 / 24, 1 / 12, 1 / 6],
            [1 / 24, -1 / 12, 1 / 6],
            [0, 0, 1],
        ],
        "AT": [[1, 1, 1, 1, 1, 0], [0, 1, -1, 2, -2, 0], [0, 1, 1, 4, 4, 0], [0, 1, -1, 8, -8, 1]],
    },
}


def _combine(coefs: list[float], terms: list[torch.Tensor], out: torch.Tensor | None = None) -> torch.Tensor:
    """``Σ coefs[i] · terms[i]`` over the non-zero coefficients (into ``out`` when given)."""
    first = True
    for c, t in zip(coefs, terms):
        if c == 0:
            continue
        if first:
            out = torch.mul(t, c, out=out) if out is not None else t * c
            first = False
        else:
            out.add_(t, alpha=c)
    assert out is not None
    return out


def transform_weight(weight: torch.Tensor, m: int = 4, out: torch.Tensor | None = None) -> torch.Tensor:
    """``U = G g Gᵀ`` of a ``(K, C, 3, 3)`` filter as an ``(α², C, K)`` view (memory ``(α², K, C)``).

    One product ``(G ⊗ G) @ g`` with the 9 filter taps as the inner dimension (no copy of the filter);
    the result is not kept between calls (4× the filter's memory per conv). ``out``: an earlier result
    of the same shape whose memory is reused (writing a fresh 151 MB buffer costs more than the product).
    """
    g = torch.tensor(TRANSFORMS[m]["G"], dtype=torch.float64)
    gg = torch.kron(g, g).to(device=weight.device, dtype=weight.dtype)  # (α², 9): [a·α+b, i·3+j]
    K, C = weight.shape[:2]
    a = m + 2
    buf = None
    if out is not None and out.shape == (a * a, C, K) and out.dtype == weight.dtype:
        buf = out.transpose(1, 2).reshape(a * a, K * C)  # a view: `out` is a transposed contiguous buffer
    buf = torch.mm(gg, weight.detach().reshape(K * C, 9).T, out=buf)
    return buf.view(a * a, K, C).transpose(1, 2)


def winograd_conv3x3(
    x: torch.Tensor, u: torch.Tensor, bias: torch.Tensor | None = None, m: int = 4, chunk: int = 1
) -> torch.Tensor:
    """3×3 conv, padding 1, stride 1, as Winograd F(m×m, 3×3).

    Args:
        x: ``(N, C, H, W)`` input.
        u: ``(α², C, K)`` transformed filter (:func:`transform_weight` with the same ``m``).
        bias: ``(K,)`` or None.
        m: output tile size (2 or 4).
        chunk: images per pass (bounds the transformed tiles' memory: ~α²/m² × the input per image).

    Returns:
        ``(N, K, H, W)`` contiguous.
    """
    N, C, H, W = x.shape
    a = m + 2
    if u.shape[:2] != (a * a, C):
        raise ValueError(
            f"winograd_conv3x3: filter transform {tuple(u.shape)} does not fit F({m}x{m}) and C={C}"
        )
    K = u.shape[2]
    bt, at = TRANSFORMS[m]["BT"], TRANSFORMS[m]["AT"]
    nh, nw = -(-H // m), -(-W // m)  # tiles per column / row (the last ones overhang, zero-padded)
    y = x.new_empty(N, K, H, W)
    # work buffers allocated once and reused by every chunk (fresh ones per image cost their page faults)
    n = min(chunk, N)
    xp = x.new_zeros(n, m * nh + 2, m * nw + 2, C)  # the border and the overhang stay zero
    v = x.new_empty(a * a, n * nh * nw, C)
    prod = x.new_empty(a * a, n * nh * nw, K)
    rows = [x.new_empty(n, nh, nw, max(C, K)) for _ in range(a)]
    out = x.new_empty(n, nh, m, nw, m, K)
    for n0 in range(0, N, chunk):
        xs = x[n0 : n0 + chunk]
        n = xs.shape[0]
        # channels-last, zero-padded by 1 (and to whole tiles): tile (i, j) starts at row m·i, column m·j
        xp[:n, 1 : H + 1, 1 : W + 1].copy_(xs.permute(0, 2, 3, 1))
        d = [[xp[:n, r::m, c::m][:, :nh, :nw] for c in range(a)] for r in range(a)]  # tile element (r, c)
        vn = v[:, : n * nh * nw].view(a, a, n, nh, nw, C)
        for i in range(a):  # V = Bᵀ d B, rows then columns
            r_i = [_combine(bt[i], [d[r][c] for r in range(a)], out=rows[c][:n, ..., :C]) for c in range(a)]
            for j in range(a):
                _combine(bt[j], r_i, out=vn[i, j])
        pn = torch.bmm(v[:, : n * nh * nw], u, out=prod[:, : n * nh * nw]).view(a, a, n, nh, nw, K)
        on = out[:n]
        for p in range(m):  # Y = Aᵀ M A
            r_p = [_combine(at[p], [pn[i, j] for i in range(a)], out=rows[j][:n, ..., :K]) for j in range(a)]
            for q in range(m):
                _combine(at[q], r_p, out=on[:, :, p, :, q])
        y[n0 : n0 + n] = on.view(n, nh * m, nw * m, K)[:, :H, :W].permute(0, 3, 1, 2)
    if bias is not None:
        y += bias.view(1, K, 1, 1)
    return y
