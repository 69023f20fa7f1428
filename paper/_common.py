"""Helpers shared by the figure scripts: paths and JSON output (no algorithms here)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

FIGURES = Path(os.environ.get("NTGPY_FIGURES", Path(__file__).resolve().parent.parent / "figures"))


def _clean(obj):
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


def write_json(name, data):
    """Write ``figures/<name>.json`` (NaN/inf become null) and return its path."""
    FIGURES.mkdir(parents=True, exist_ok=True)
    path = FIGURES / f"{name}.json"
    path.write_text(json.dumps(_clean(data), indent=1) + "\n")
    return path


def figure_path(name):
    FIGURES.mkdir(parents=True, exist_ok=True)
    return FIGURES / f"{name}.png"
