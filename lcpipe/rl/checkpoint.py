"""Self-describing checkpoints: safetensors weights plus the resolved config, never a pickle.

Layout (LeRobot-style)::

    runs/<name>/checkpoints/
        step_0000040000/
            model.safetensors        online Q-network: weights + observation normalization buffers
            train_state.safetensors  target network (``target.*``) and Adam state (``optim.*``)
            meta.json                format + version, step, resolved TrainConfig, observation
                                     spec, lcpipe/torch/numpy/safetensors versions, dataset ids,
                                     RNG states
        last                         text file holding the name of the newest complete step folder

A step folder is written under a temporary name and renamed when complete, then ``last`` is
replaced atomically, so a crash (or a NaN in training) leaves the last good checkpoint in place.
:func:`load_checkpoint` reads only tensors and JSON (no code runs) and turns anything missing,
corrupt or of an unknown format version into a one-line :class:`~lcpipe.errors.CheckpointError`
naming the path.
"""

from __future__ import annotations

import datetime
import json
import os
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import safetensors
import torch
from safetensors.torch import load_file, save_file
from torch import Tensor

import lcpipe
from lcpipe.config import flatten_dotted, parse, to_dict
from lcpipe.errors import CheckpointError
from lcpipe.observation import spec_fields
from lcpipe.rl.config import RESUMABLE_KEYS, TrainConfig
from lcpipe.rl.qnet import QNetwork

FORMAT = "lcpipe.rl.checkpoint"
FORMAT_VERSION = 1
MODEL_FILE = "model.safetensors"
STATE_FILE = "train_state.safetensors"
META_FILE = "meta.json"
LAST = "last"
BEST = "best"  # online runs: see lcpipe.rl.selection


def step_dir_name(step: int) -> str:
    """The zero-padded folder name of a step: ``step_0000040000``."""
    return f"step_{step:010d}"


@dataclass
class Checkpoint:
    """A loaded checkpoint. ``train_state`` is only read when asked for (resuming)."""

    path: Path
    step: int
    config: TrainConfig
    meta: dict[str, Any]
    model: QNetwork
    train_state: dict[str, Tensor] | None = None


def save_checkpoint(
    checkpoints_dir: Path,
    step: int,
    cfg: TrainConfig,
    model: QNetwork,
    *,
    train_state: Mapping[str, Tensor] | None = None,
    dataset_ids: Sequence[str] = (),
    extra_meta: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``checkpoints_dir/step_<step>/`` atomically, point ``last`` at it, return its path.

    ``train_state`` holds what resuming needs beyond the model (the trainer passes the target
    network as ``target.*`` and the optimizer state as ``optim.*``).
    """
    checkpoints_dir.mkdir(parents=True, exist_ok=True)
    final = checkpoints_dir / step_dir_name(step)
    tmp = checkpoints_dir / f".{final.name}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    file_meta = {"format": FORMAT, "format_version": str(FORMAT_VERSION)}
    save_file(_contiguous(model.state_dict()), str(tmp / MODEL_FILE), metadata=file_meta)
    save_file(_contiguous(train_state or {}), str(tmp / STATE_FILE), metadata=file_meta)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "step": int(step),
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "observation_spec": cfg.observation,
        "observation_fields": list(spec_fields(cfg.observation)),
        "obs_dim": model.obs_dim,
        "obs_mean": model.obs_mean.tolist(),
        "obs_std": model.obs_std.tolist(),
        "config": to_dict(cfg),
        "dataset_ids": list(dataset_ids),
        "versions": {
            "lcpipe": lcpipe.__version__,
            "torch": torch.__version__,
            "numpy": np.__version__,
            "safetensors": safetensors.__version__,
        },
        **(dict(extra_meta) if extra_meta else {}),
    }
    (tmp / META_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    write_pointer(final, LAST)
    return final


def write_pointer(step_dir: Path, name: str) -> None:
    """Point ``checkpoints/<name>`` (``last``, ``best``) at ``step_dir``, atomically."""
    tmp = step_dir.parent / f".{name}.tmp"
    tmp.write_text(step_dir.name + "\n")
    os.replace(tmp, step_dir.parent / name)


def resolve_checkpoint(path: Path) -> Path:
    """The step folder meant by a step folder, a pointer file (``checkpoints/last``,
    ``checkpoints/best``), a ``checkpoints/`` folder or a run folder (both: ``last``)."""
    path = Path(path)
    if (path / META_FILE).is_file():
        return path
    pointers = [path] if path.name in (LAST, BEST) else [path / LAST, path / "checkpoints" / LAST]
    for pointer in pointers:
        if pointer.is_file():
            target = pointer.parent / pointer.read_text().strip()
            if not (target / META_FILE).is_file():
                raise CheckpointError(f"{pointer}: points at {target.name}, which is incomplete")
            return target
    if not path.exists():
        raise CheckpointError(f"{path}: checkpoint not found")
    raise CheckpointError(
        f"{path}: not a checkpoint (no {META_FILE}, no '{LAST}' pointer, no checkpoints/{LAST})"
    )


def load_checkpoint(path: Path | str, *, train_state: bool = False) -> Checkpoint:
    """Load a checkpoint's config and online model (and, if asked, the target/optimizer state)."""
    step_dir = resolve_checkpoint(Path(path))
    try:
        meta = json.loads((step_dir / META_FILE).read_text())
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise CheckpointError(f"{step_dir / META_FILE}: not an lcpipe RL checkpoint")
        version = meta.get("format_version")
        if version != FORMAT_VERSION:
            raise CheckpointError(
                f"{step_dir / META_FILE}: checkpoint format version {version!r} is not supported "
                f"(this lcpipe {lcpipe.__version__} reads version {FORMAT_VERSION}); "
                "load it with the lcpipe version that wrote it"
            )
        cfg = parse(TrainConfig, meta["config"], source=str(step_dir / META_FILE))
        _check_observation(step_dir / META_FILE, cfg.observation, meta)
        model = QNetwork(int(meta["obs_dim"]), cfg.network)
        model.load_state_dict(load_file(str(step_dir / MODEL_FILE)), strict=True)
        state = load_file(str(step_dir / STATE_FILE)) if train_state else None
        step = int(meta["step"])
    except CheckpointError:
        raise
    except Exception as exc:  # OSError, JSON, safetensors, state-dict mismatch, bad config
        raise CheckpointError(f"{step_dir}: corrupt checkpoint ({_one_line(exc)})") from None
    model.eval()
    return Checkpoint(
        path=step_dir, step=step, config=cfg, meta=meta, model=model, train_state=state
    )


def _check_observation(file: Path, spec: str, meta: Mapping[str, Any]) -> None:
    """Refuse a checkpoint whose observation does not match the spec of this lcpipe."""
    fields = list(spec_fields(spec))
    trained = meta.get("observation_fields", fields)
    if list(trained) != fields or int(meta["obs_dim"]) != len(fields):
        raise CheckpointError(
            f"{file}: observation_fields = {trained} (obs_dim {meta['obs_dim']}) do not match "
            f"spec {spec!r} of this lcpipe ({fields}); evaluate it with the lcpipe version that "
            "trained it"
        )


def check_resumable(ckpt: Checkpoint, cfg: TrainConfig) -> None:
    """Refuse to resume ``ckpt`` with a config that differs outside :data:`RESUMABLE_KEYS`."""
    old, new = flatten_dotted(to_dict(ckpt.config)), flatten_dotted(to_dict(cfg))
    diffs = [
        f"{k} ({old.get(k)!r} -> {new.get(k)!r})"
        for k in sorted(old.keys() | new.keys())
        if k not in RESUMABLE_KEYS and old.get(k) != new.get(k)
    ]
    if diffs:
        raise CheckpointError(
            f"{ckpt.path}: cannot resume with a changed config: {', '.join(diffs)}; "
            "restore these values or start a new run"
        )


def train_state_part(ckpt: Checkpoint, prefix: str) -> dict[str, Tensor]:
    """The tensors of ``ckpt.train_state`` under ``prefix.`` (prefix removed)."""
    if ckpt.train_state is None:
        raise ValueError("load the checkpoint with train_state=True to resume")
    p = prefix + "."
    return {k.removeprefix(p): v for k, v in ckpt.train_state.items() if k.startswith(p)}


def _contiguous(tensors: Mapping[str, Tensor]) -> dict[str, Tensor]:
    return {k: v.detach().contiguous().clone() for k, v in tensors.items()}


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"
