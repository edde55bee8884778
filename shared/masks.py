"""Run-length encoding of binary masks: row-major runs, the first run counts zeros."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from shared.messages import RLEMask


def encode_mask(mask: NDArray[np.bool_]) -> RLEMask:
    """(H, W) boolean mask to run lengths."""
    if mask.ndim != 2:
        raise ValueError(f"mask must be 2-D, got shape {mask.shape}")
    flat = np.asarray(mask, dtype=bool).reshape(-1)
    changes = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate(([0], changes, [flat.size]))
    runs = np.diff(bounds)
    if flat.size and flat[0]:
        runs = np.concatenate(([0], runs))
    return RLEMask(height=mask.shape[0], width=mask.shape[1], runs=runs.astype("<u4").tobytes())


def run_lengths(rle: RLEMask) -> NDArray[np.uint32]:
    """The runs as a read-only uint32 array (a view of the message, no copy)."""
    return np.frombuffer(rle.runs, dtype="<u4")


def decode_mask(rle: RLEMask) -> NDArray[np.bool_]:
    """Run lengths back to an (H, W) boolean mask."""
    counts = run_lengths(rle)
    values = np.zeros(counts.size, dtype=bool)
    values[1::2] = True
    flat = np.repeat(values, counts)
    return flat.reshape(rle.height, rle.width)


def mask_area(rle: RLEMask) -> int:
    return int(run_lengths(rle)[1::2].sum())
