"""Metric inputs as float64 NumPy copies, whether they come as arrays or torch tensors."""

from __future__ import annotations

import numpy as np

from prism.core.errors import InputError


def as_float64(x, name: str) -> np.ndarray:
    """A float64 NumPy copy of an array or a torch tensor (detached, on the CPU).

    Raises:
        InputError naming `name`: not numeric.
    """
    if hasattr(x, "detach"):  # torch.Tensor, without importing torch here
        x = x.detach().cpu().numpy()
    try:
        return np.array(x, dtype=np.float64, copy=True)
    except (TypeError, ValueError):
        raise InputError(name, f"expected a numeric array, got {type(x).__name__}") from None
