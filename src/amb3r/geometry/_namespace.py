"""The array namespace of an input: NumPy for an ndarray, torch for a tensor (imported only then).

Functions written once for both (:mod:`.umeyama`, the quaternion conversions of :mod:`.rotations`)
use only operations NumPy (>= 2) and torch share, so the torch-free paths (trajectory files, the ATE
tool) run the same lines as the batched torch ones without importing torch.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def array_namespace(x: Any, where: str) -> Any:
    """``numpy`` for an ``np.ndarray``, ``torch`` for a ``torch.Tensor``; ``TypeError`` otherwise."""
    if isinstance(x, np.ndarray):
        return np
    if type(x).__module__.split(".")[0] == "torch":
        import torch

        return torch
    raise TypeError(f"{where}: expected a numpy.ndarray or torch.Tensor, got {type(x).__name__}")


def take_along_axis(xp: Any, x: Any, index: Any, axis: int) -> Any:
    """``x`` gathered at ``index`` along ``axis`` (NumPy ``take_along_axis``, ``torch.gather``)."""
    return np.take_along_axis(x, index, axis=axis) if xp is np else xp.gather(x, axis, index)
