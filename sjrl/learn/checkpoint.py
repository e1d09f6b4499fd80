"""Checkpoints: ``NAME.pt`` (torch state dicts, guidance array) beside ``NAME.json`` (metadata).

The metadata names the map (by name and content digest), the model, the agent count, the
method, the observation layout, the training configuration, the final metrics, the sjrl
version and the command that produced it. Loading a checkpoint for another map, model or
observation layout is an error that says which one differs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import sjrl
from sjrl.errors import CheckpointError
from sjrl.grid import Map

FORMAT = "sjrl-checkpoint/1"


@dataclass
class Checkpoint:
    """What a trained method leaves behind: network weights and/or a guidance graph."""

    meta: dict[str, Any]
    agent_state: dict | None = None  # AgentNet state dict (sarl, sjrl)
    critic_state: dict | None = None
    guidance_state: dict | None = None  # GuidanceNet state dict (serl, sjrl)
    guidance: np.ndarray | None = None  # w[V, 5] used at inference (serl, sjrl, cmaes)


def paths(stem: str | Path) -> tuple[Path, Path]:
    """(NAME.pt, NAME.json) for a path with or without either suffix."""
    stem = Path(stem)
    if stem.suffix in (".pt", ".json"):
        stem = stem.with_suffix("")
    return stem.with_suffix(".pt"), stem.with_suffix(".json")


def save(stem: str | Path, ckpt: Checkpoint) -> tuple[Path, Path]:
    """Write both files atomically enough for a training loop (tmp file, then rename)."""
    import torch

    pt, meta_path = paths(stem)
    pt.parent.mkdir(parents=True, exist_ok=True)
    meta = {"format": FORMAT, "sjrl_version": sjrl.__version__, **ckpt.meta}
    blob = {
        "agent": ckpt.agent_state,
        "critic": ckpt.critic_state,
        "guidance_net": ckpt.guidance_state,
        "guidance": None if ckpt.guidance is None else torch.from_numpy(ckpt.guidance),
    }
    tmp = pt.with_suffix(".pt.tmp")
    torch.save(blob, tmp)
    tmp.replace(pt)
    meta_path.write_text(json.dumps(meta, indent=1, default=_plain) + "\n")
    return pt, meta_path


def load(
    stem: str | Path,
    map_: Map | None = None,
    model: str | None = None,
    obs_layout: str | None = None,
) -> Checkpoint:
    """Read a checkpoint; CheckpointError if it does not fit ``map_``/``model``/layout."""
    import torch

    pt, meta_path = paths(stem)
    for path in (pt, meta_path):
        if not path.is_file():
            raise CheckpointError(f"checkpoint file not found: {path}")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise CheckpointError(f"{meta_path}: not a checkpoint description ({err})") from None
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{meta_path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if map_ is not None and meta.get("map_digest") != map_.digest():
        raise CheckpointError(
            f"{meta_path}: trained on map {meta.get('map')!r}, not on {map_.name!r} "
            "(another grid); train a checkpoint for this map"
        )
    if model is not None and meta.get("model") != model:
        raise CheckpointError(
            f"{meta_path}: trained for model {meta.get('model')!r}, not {model!r}"
        )
    if obs_layout is not None and meta.get("obs_layout") not in (None, obs_layout):
        raise CheckpointError(
            f"{meta_path}: observation layout {meta.get('obs_layout')!r}, this code "
            f"builds {obs_layout!r}"
        )
    try:
        blob = torch.load(pt, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds for a damaged file
        raise CheckpointError(f"{pt}: cannot read checkpoint ({err})") from None
    guidance = blob.get("guidance")
    return Checkpoint(
        meta=meta,
        agent_state=blob.get("agent"),
        critic_state=blob.get("critic"),
        guidance_state=blob.get("guidance_net"),
        guidance=None if guidance is None else guidance.numpy().astype(np.float64),
    )


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
