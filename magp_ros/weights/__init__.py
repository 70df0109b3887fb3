"""Shipped MAGP weights (safetensors, config in the file's metadata) and their loader."""
from __future__ import annotations

import json
import os

DEFAULT_WEIGHTS = os.path.join(os.path.dirname(__file__), "magp.safetensors")


class WeightsError(RuntimeError):
    """The weights file is missing or does not fit the model."""


def load_state(path=None):
    """-> (state_dict, config dict, metadata dict) from a safetensors file (default: shipped)."""
    from safetensors import safe_open

    path = path or DEFAULT_WEIGHTS
    if not os.path.isfile(path):
        raise WeightsError(f"weights file not found: {path} (train with `magp_train`, or pass weights:=PATH)")
    with safe_open(path, framework="pt") as f:
        meta = f.metadata() or {}
        state = {k: f.get_tensor(k) for k in f.keys()}
    if "config" not in meta:
        raise WeightsError(f"{path}: no model config in the safetensors metadata; not a MAGP weights file")
    return state, json.loads(meta["config"]), meta
