"""The time series of a run: one dict of equal-length arrays, saved as ``signals.npz``.

Both the in-process simulation and a bus run produce the plant's record (truth, per cycle) and the
controller's record (per feedback frame it answered, tagged with the cycle index k). :func:`merge`
puts them on the plant's cycle grid; cycles the controller never answered hold its previous value.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.errors import RecordingError

SIGNAL_KEYS = ("t", "speed", "speed_ref", "iq", "id", "iq_ref", "torque", "load_torque", "d_hat",
               "d_true", "sliding", "vehicle_speed", "grade", "inv_state", "ctrl_state", "voltage_limited")
#: the controller's signals :func:`merge` puts on the plant's cycle grid (the rest are the plant's)
HELD_CTRL_SIGNALS = ("d_hat", "sliding", "ctrl_state")


def merge(plant: dict[str, np.ndarray], ctrl: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    n = len(plant["t"])
    out = dict(plant)
    k = ctrl["k"].astype(np.int64) if len(ctrl.get("k", ())) else np.zeros(0, dtype=np.int64)
    valid = (k >= 0) & (k < n)
    for name in HELD_CTRL_SIGNALS:
        col = np.full(n, np.nan)
        if len(k):
            col[k[valid]] = ctrl[name][valid]
        # hold the last value over cycles without an answer
        idx = np.where(np.isnan(col), 0, np.arange(n))
        np.maximum.accumulate(idx, out=idx)
        held = col[idx]
        held[np.isnan(held)] = 0.0
        out[name] = held
    return {key: out[key] for key in SIGNAL_KEYS if key in out}


def save(path: Path, signals: dict[str, np.ndarray], **meta: str) -> None:
    """Write ``signals.npz`` atomically: a full disk leaves the previous file (or none), never a torn one."""
    from hil.record.outputs import atomic_write

    arrays = {**signals, **{f"meta_{k}": np.array(v) for k, v in meta.items()}}
    atomic_write(Path(path), lambda f: np.savez_compressed(f, **arrays))


def load(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path) as data:
            return {k: data[k] for k in data.files if not k.startswith("meta_")}
    except (OSError, ValueError, EOFError) as exc:
        raise RecordingError(f"{path}: cannot read signals: {exc or type(exc).__name__}") from None
