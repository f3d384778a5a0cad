"""Trajectory metrics: timestamp association, Umeyama alignment, ATE and RPE — evo's definitions.

Everything is NumPy float64 (no torch import, so the stand-alone ``amb3r-eval mode=ate`` starts fast).
Poses are camera-to-world ``(N, 4, 4)``; positions ``(N, 3)``; timestamps ``(N,)`` seconds.

- Association (:func:`associate`) is evo's ``sync.associate_trajectories`` with ``nearest_time``:
  start from the trajectory with fewer poses, give each of its stamps the nearest stamp of the other
  within ``max_diff`` (ties go to the earlier stamp; not one-to-one); no interpolation.
- ATE (:func:`ate`) is evo's APE with ``PoseRelation.translation_part`` after ``align`` (Umeyama
  Sim(3) with ``correct_scale=True``, SE(3), or none); statistics as ``get_all_statistics``.
- RPE (:func:`rpe`) is evo's RPE with ``delta`` frames (consecutive or all pairs),
  ``E_i = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)``, translation norm or rotation angle.
"""

from __future__ import annotations

import numpy as np

from amb3r.errors import DataError, InputError
from amb3r.geometry.rotations import rotation_magnitude
from amb3r.geometry.umeyama import umeyama_solve

__all__ = [
    "associate",
    "umeyama",
    "apply_sim3",
    "align_trajectory",
    "error_statistics",
    "ate",
    "ate_all_and_keyframes",
    "rpe",
]

ALIGN_MODES = ("sim3", "se3", "none")


def _as_f64(x: object, name: str, trailing: tuple[int, ...]) -> np.ndarray:
    if hasattr(x, "detach"):  # torch tensor without importing torch here
        x = x.detach().cpu().numpy()
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != len(trailing) + 1 or arr.shape[1:] != trailing:
        raise InputError(f"{name} must have shape (N, {', '.join(map(str, trailing))}), got {arr.shape}")
    return arr


def _positions(poses_or_points: object, name: str) -> np.ndarray:
    """``(N, 3)`` positions from ``(N, 3)`` points or ``(N, 3|4, 4)`` poses."""
    if hasattr(poses_or_points, "detach"):
        poses_or_points = poses_or_points.detach().cpu().numpy()
    arr = np.asarray(poses_or_points, dtype=np.float64)
    if arr.ndim == 3 and arr.shape[1:] in ((4, 4), (3, 4)):
        return arr[:, :3, 3].copy()
    if arr.ndim == 2 and arr.shape[1] == 3:
        return arr.copy()
    raise InputError(f"{name} must be positions (N, 3) or poses (N, 4, 4), got shape {arr.shape}")


def _match_nearest(
    stamps_1: np.ndarray, stamps_2: np.ndarray, max_diff: float
) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(i1, i2)``: for each ``stamps_1[i1]`` the nearest ``stamps_2[i2]`` within ``max_diff``."""
    n2 = len(stamps_2)
    if n2 == 0 or len(stamps_1) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if not np.all(np.diff(stamps_2) >= 0):
        # unsorted: the first global minimum wins, as in a linear search
        diffs = np.abs(stamps_2[None, :] - stamps_1[:, None])
        best = np.argmin(diffs, axis=1)
        keep = diffs[np.arange(len(stamps_1)), best] <= max_diff
        return np.flatnonzero(keep), best[keep]
    in_range = (stamps_1 >= stamps_2[0] - max_diff) & (stamps_1 <= stamps_2[-1] + max_diff)
    upper = np.minimum(np.searchsorted(stamps_2, stamps_1, side="right"), n2 - 1)
    diff_up = stamps_2[upper] - stamps_1
    has_lower = upper > 0
    diff_lo = np.where(has_lower, stamps_1 - stamps_2[np.maximum(upper - 1, 0)], np.inf)
    take_up = (diff_up <= max_diff) & (diff_up < diff_lo)
    take_lo = ~take_up & (diff_lo <= max_diff) & (diff_lo <= diff_up)
    keep = in_range & (take_up | take_lo)
    best = np.where(take_up, upper, upper - 1)
    return np.flatnonzero(keep), best[keep].astype(np.int64)


def associate(
    stamps_a: np.ndarray, stamps_b: np.ndarray, max_diff: float = 0.01, offset_b: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Match two timestamp lists as evo's ``associate_trajectories`` (nearest time, no interpolation).

    Args:
        stamps_a: ``(Na,)`` seconds (evo's first trajectory, e.g. the reference).
        stamps_b: ``(Nb,)`` seconds (evo's second trajectory).
        max_diff: largest allowed ``|t_a - (t_b + offset_b)|`` in seconds (evo's default 0.01).
        offset_b: time offset added to ``stamps_b`` for the matching only.

    Returns:
        ``(ia, ib)`` integer index arrays of equal length ``M``: pose ``ia[k]`` of a goes with pose
        ``ib[k]`` of b. Ordered by the trajectory with fewer poses (which keeps each of its poses at
        most once); an index of the longer one may repeat.

    Raises:
        DataError: no pair of stamps is within ``max_diff``.
    """
    a = np.asarray(stamps_a, dtype=np.float64).reshape(-1)
    b = np.asarray(stamps_b, dtype=np.float64).reshape(-1) + offset_b
    if len(b) > len(a):
        ia, ib = _match_nearest(a, b, max_diff)
    else:
        ib, ia = _match_nearest(b, a, max_diff)
    if len(ia) == 0:
        span = lambda s: f"[{s.min():.6f}, {s.max():.6f}]" if len(s) else "[]"  # noqa: E731
        raise DataError(
            f"no matching timestamps within {max_diff} s (first trajectory spans {span(a)}, second "
            f"{span(b)} after offset {offset_b}); check that both files use the same clock, or pass a "
            "larger max_diff / an offset"
        )
    return ia, ib


def umeyama(
    src: np.ndarray, tgt: np.ndarray, with_scale: bool = True
) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity ``tgt ≈ s R src + t`` (Umeyama 1991), as evo computes it.

    A float64 NumPy wrapper of :func:`amb3r.geometry.umeyama.umeyama_solve` (the one solve, shared
    with the torch ``umeyama_alignment``) with evo's checks.

    Args:
        src: ``(N, 3)`` points to move (the estimate).
        tgt: ``(N, 3)`` reference points.
        with_scale: estimate ``s`` (Sim(3)); otherwise ``s = 1`` (SE(3)).

    Returns:
        ``R (3, 3)``, ``t (3,)``, ``s`` (float).

    Raises:
        DataError: fewer than 2 points or a degenerate (rank < 2) cross-covariance.
    """
    src = _as_f64(src, "src", (3,))
    tgt = _as_f64(tgt, "tgt", (3,))
    if src.shape != tgt.shape:
        raise InputError(f"umeyama: src {src.shape} and tgt {tgt.shape} differ in shape")
    n = len(src)
    if n < 2:
        raise DataError(f"umeyama alignment needs at least 2 matched poses, got {n}")
    with np.errstate(divide="ignore", invalid="ignore"):  # degenerate input is rejected just below
        rot, trans, scale, d = umeyama_solve(src, tgt, scale=None if with_scale else 1.0)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < 2:
        raise DataError(
            f"degenerate point configuration ({n} matched positions are (nearly) identical or collinear "
            "in a way that fixes no rotation); Umeyama alignment is not possible — use align=none"
        )
    return rot, trans, float(scale)


def apply_sim3(poses: np.ndarray, rot: np.ndarray, trans: np.ndarray, scale: float) -> np.ndarray:
    """``(N, 4, 4)`` poses moved by the similarity: positions ``s R p + t``, orientations ``R R_i``.

    This is what evo's ``PosePath3D.align`` does to an estimate (scale positions, then transform).
    """
    poses = _as_f64(poses, "poses", (4, 4))
    out = poses.copy()
    out[:, :3, :3] = rot @ poses[:, :3, :3]
    out[:, :3, 3] = scale * poses[:, :3, 3] @ rot.T + trans
    return out


def align_trajectory(
    est: np.ndarray, gt: np.ndarray, align: str = "sim3"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Align an estimate to the reference by their positions.

    Args:
        est: ``(N, 4, 4)`` poses or ``(N, 3)`` positions of the estimate.
        gt: the same for the reference (matched one-to-one with ``est``).
        align: ``"sim3"`` (Umeyama with scale, evo ``--align --correct_scale``), ``"se3"``
            (``--align``) or ``"none"``.

    Returns:
        aligned estimate (same shape as ``est``), ``R (3, 3)``, ``t (3,)``, ``s``.
    """
    if align not in ALIGN_MODES:
        raise InputError(f"unknown alignment {align!r}; expected one of {list(ALIGN_MODES)}")
    p_est, p_gt = _positions(est, "est"), _positions(gt, "gt")
    if len(p_est) != len(p_gt):
        raise InputError(f"est has {len(p_est)} poses and gt {len(p_gt)}; associate them first")
    if align == "none":
        rot, trans, scale = np.eye(3), np.zeros(3), 1.0
    else:
        rot, trans, scale = umeyama(p_est, p_gt, with_scale=align == "sim3")
    est_arr = np.asarray(est.detach().cpu().numpy() if hasattr(est, "detach") else est, dtype=np.float64)
    if est_arr.ndim == 2:
        aligned = scale * est_arr @ rot.T + trans
    else:
        full = np.tile(np.eye(4), (len(est_arr), 1, 1))
        full[:, : est_arr.shape[1], :] = est_arr
        aligned = apply_sim3(full, rot, trans, scale)
    return aligned, rot, trans, scale


def error_statistics(errors: np.ndarray) -> dict[str, float]:
    """evo's ``get_all_statistics``: rmse, mean, median, std, min, max, sse of ``errors (N,)``."""
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    if e.size == 0:
        raise DataError("no errors to summarise (0 matched poses)")
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
        "sse": float(np.sum(e**2)),
    }


def ate(est: np.ndarray, gt: np.ndarray, align: str = "sim3") -> dict[str, float]:
    """Absolute trajectory error (translation part) after alignment, in the input unit (metres).

    Args:
        est: ``(N, 4, 4)`` camera-to-world poses or ``(N, 3)`` positions, matched to ``gt`` by index.
        gt: ``(N, 4, 4)`` or ``(N, 3)`` reference.
        align: ``"sim3"`` (the reference's VO/SLAM protocol), ``"se3"`` or ``"none"``.

    Returns:
        ``{"rmse", "mean", "median", "std", "min", "max", "sse", "scale", "num_poses"}`` plus the
        alignment as ``"rotation"`` (3x3 nested list) and ``"translation"`` (3 list).
    """
    aligned, rot, trans, scale = align_trajectory(est, gt, align)
    err = np.linalg.norm(_positions(aligned, "est") - _positions(gt, "gt"), axis=-1)
    out: dict = error_statistics(err)
    out.update(
        scale=float(scale), num_poses=int(len(err)), rotation=rot.tolist(), translation=trans.tolist()
    )
    return out


def ate_all_and_keyframes(
    est: np.ndarray, gt: np.ndarray, kf_idx: np.ndarray | None = None, align: str = "sim3"
) -> dict[str, float | None]:
    """The VO table's ATE RMSE: ``ate_all`` over every frame, ``ate_kf`` over the keyframes only.

    The keyframe subset gets its own alignment (as the reference evaluates it); with fewer than 2
    keyframes ``ate_kf`` is ``None``.

    Args:
        est, gt: ``(N, 4, 4)`` poses (or ``(N, 3)`` positions) matched by index.
        kf_idx: ``(K,)`` keyframe indices into the N frames, or None.
    """
    out: dict[str, float | None] = {"ate_all": ate(est, gt, align)["rmse"], "ate_kf": None}
    if kf_idx is not None and len(kf_idx) >= 2:
        idx = np.asarray(kf_idx, dtype=np.int64)
        out["ate_kf"] = ate(np.asarray(est)[idx], np.asarray(gt)[idx], align)["rmse"]
    return out


def _inv_se3(poses: np.ndarray) -> np.ndarray:
    inv = np.tile(np.eye(4), (len(poses), 1, 1))
    rt = np.transpose(poses[:, :3, :3], (0, 2, 1))
    inv[:, :3, :3] = rt
    inv[:, :3, 3] = -np.einsum("nij,nj->ni", rt, poses[:, :3, 3])
    return inv


def rpe(
    est: np.ndarray,
    gt: np.ndarray,
    delta: int = 1,
    all_pairs: bool = False,
    relation: str = "translation",
    align: str = "none",
) -> dict[str, float]:
    """Relative pose error with a frame step, as evo's ``RPE(delta_unit=frames)``.

    Pairs ``(i, i + delta)``: with ``all_pairs`` every ``i``; otherwise ``i = 0, delta, 2·delta, …``
    (evo's default). ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` with ``Q`` the reference and ``P`` the estimate.

    Args:
        est, gt: ``(N, 4, 4)`` camera-to-world poses matched by index.
        delta: frame step (>= 1).
        relation: ``"translation"`` (``‖t(E)‖``, metres) or ``"rotation_deg"`` (angle of ``R(E)``).
        align: optional alignment of the estimate first (``"sim3"`` changes the translation scale).

    Returns:
        error statistics (see :func:`error_statistics`) plus ``num_pairs``.
    """
    est = _as_f64(est, "est", (4, 4))
    gt = _as_f64(gt, "gt", (4, 4))
    if len(est) != len(gt):
        raise InputError(f"est has {len(est)} poses and gt {len(gt)}; associate them first")
    if int(delta) != delta or delta < 1:
        raise InputError(f"rpe: delta must be a positive integer number of frames, got {delta}")
    delta = int(delta)
    if align != "none":
        est = align_trajectory(est, gt, align)[0]
    n = len(est)
    if all_pairs:
        i = np.arange(0, max(n - delta, 0))
        j = i + delta
    else:
        ids = np.arange(0, n, delta)
        i, j = ids[:-1], ids[1:]
    if len(i) == 0:
        raise DataError(f"rpe: no pose pairs with delta={delta} in {n} poses")
    q_rel = _inv_se3(gt[i]) @ gt[j]
    p_rel = _inv_se3(est[i]) @ est[j]
    e = _inv_se3(q_rel) @ p_rel
    if relation == "translation":
        err = np.linalg.norm(e[:, :3, 3], axis=-1)
    elif relation == "rotation_deg":
        # rotation-vector norm, accurate near 0 (arccos of the trace is not), as evo's so3_log_angle
        err = rotation_magnitude(e[:, :3, :3], degrees=True)
    else:
        raise InputError(f"rpe: unknown relation {relation!r}; expected 'translation' or 'rotation_deg'")
    out: dict = error_statistics(err)
    out["num_pairs"] = int(len(err))
    return out
