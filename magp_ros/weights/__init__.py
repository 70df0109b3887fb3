"""Shipped MAGP weights (safetensors, config in the file's metadata): their loader and writer.

Weights are read only as safetensors: a header of tensor shapes and dtypes, then raw numbers,
so loading a file cannot run code (unlike pickle / torch.load). Before any tensor is used it
is checked against the model the file's own config describes (built on torch's meta device:
no memory), so a file whose tensors have other names, shapes or dtypes is refused naming the
tensor, what was expected and what the file has.
"""
from __future__ import annotations

import json
import os

DEFAULT_WEIGHTS = os.path.join(os.path.dirname(__file__), "magp.safetensors")
DEFAULT_MONO_WEIGHTS = os.path.join(os.path.dirname(__file__), "mono.safetensors")
DEFAULT_PROBE_WEIGHTS = os.path.join(os.path.dirname(__file__), "probe.safetensors")


class WeightsError(RuntimeError):
    """The weights file is missing or does not fit the model."""


def _not_safetensors(path, exc):
    with open(path, "rb") as f:
        head = f.read(4)
    if head[:1] == b"\x80" or head == b"PK\x03\x04":  # a pickle, or torch.save's zip of pickles
        what = "a pickle / torch.save file, which could run code when loaded; it is not read"
    else:
        what = f"not a safetensors file ({exc})"
    return WeightsError(f"{path}: {what}. Weights load only from .safetensors "
                        "(magp_train --export writes them)")


def _magp(cfg_d):
    from magp_ros.engine.model import MAGP, MAGPConfig

    return MAGP(MAGPConfig(**cfg_d))


def expected_tensors(cfg_d, path="", build=_magp, kind="MAGP"):
    """name -> (shape, dtype) of every tensor `build(config)` (default: MAGP) holds, without
    allocating them."""
    import torch

    try:
        with torch.device("meta"):
            model = build(cfg_d)
    except Exception as exc:  # noqa: BLE001 - any bad config value: refuse the file
        raise WeightsError(f"{path}: the model config in the metadata is unusable for a {kind} "
                           f"({type(exc).__name__}: {exc}); is it another model's weights file?") from None
    return {k: (tuple(v.shape), v.dtype) for k, v in model.state_dict().items()}


def check_state(state, expected, path=""):
    """Raise WeightsError unless ``state`` (name -> tensor) has exactly the names, shapes and
    dtypes of ``expected`` (name -> (shape, dtype))."""
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if missing or extra:
        raise WeightsError(f"{path}: tensors do not match the model: missing {missing[:8]}"
                           f"{' ...' if len(missing) > 8 else ''}, unexpected {extra[:8]}"
                           f"{' ...' if len(extra) > 8 else ''}")
    for name, (shape, dtype) in expected.items():
        got = state[name]
        if tuple(got.shape) != shape or got.dtype != dtype:
            raise WeightsError(f"{path}: tensor {name!r} is {got.dtype} {list(got.shape)}, "
                               f"expected {dtype} {list(shape)}")


def load_state(path=None, build=_magp, kind="MAGP", hint="train with `magp_train`, or pass weights:=PATH"):
    """-> (state_dict, config dict, metadata dict) from a safetensors file (default: the
    shipped MAGP weights). `build(config dict)` makes the model the file must fit (another
    net's weights: its builder, its `kind` for messages and the `hint` for a missing file).

    Raises WeightsError for a missing file, a file that is not safetensors (a pickle is never
    unpickled), or tensors that do not fit the model the file's config describes."""
    from safetensors import SafetensorError, safe_open

    path = path or DEFAULT_WEIGHTS
    if not os.path.isfile(path):
        raise WeightsError(f"weights file not found: {path} ({hint})")
    try:
        with safe_open(path, framework="pt") as f:
            meta = f.metadata() or {}
            if "config" not in meta:
                raise WeightsError(f"{path}: no model config in the safetensors metadata; not a {kind} weights file")
            try:
                cfg_d = json.loads(meta["config"])
            except ValueError as exc:
                raise WeightsError(f"{path}: the model config in the metadata is not JSON: {exc}") from None
            if not isinstance(cfg_d, dict):
                raise WeightsError(f"{path}: the model config in the metadata is not a JSON object")
            expected = expected_tensors(cfg_d, path, build, kind)
            state = {k: f.get_tensor(k) for k in f.keys()}
    except SafetensorError as exc:
        raise _not_safetensors(path, exc) from None
    check_state(state, expected, path)
    return state, cfg_d, meta


def save_state(model, path, meta=None):
    """Write `model`'s tensors as safetensors with its config (`model.cfg.to_dict()`) and `meta`
    in the metadata, beside `path` and renamed onto it, so a reader never sees half a file."""
    from safetensors.torch import save_file

    tmp = path + ".tmp"
    sd = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(sd, tmp, metadata={"config": json.dumps(model.cfg.to_dict()),
                                 **{k: str(v) for k, v in (meta or {}).items()}})
    os.replace(tmp, path)


def save_checkpoint(checkpoint, path):
    """torch.save `checkpoint` (a trainer's model, optimiser and step) beside `path` and rename
    it onto it, so an interrupted run never leaves a half-written last.pt to resume from."""
    import torch

    tmp = path + ".tmp"
    torch.save(checkpoint, tmp)
    os.replace(tmp, path)
