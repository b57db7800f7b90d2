"""The checkpoint: one torch file with everything needed to run the solver (and to resume training).

Only plain Python types and tensors are stored, so it loads with ``torch.load(weights_only=True)``. Keys:
``format``, ``version``, ``package_version``, ``config`` (SolverConfig), ``marker_names``, ``joint_names``,
``joint_parents``, ``reference_markers`` (names used for the alignment), ``reference_shape`` (their T-pose
reference, metres, centred), ``rest_offsets`` (J,3: median bone offsets in the parent's frame, for BVH output),
``normalisation`` ({"centroid": "median of visible markers", "scale": metres}), ``training`` (data summary,
epochs, last validation metrics), ``state_dict``; training state (``optimizer``, ``scheduler``, ``epoch``,
``step``, ``train_config``) when saved during training.
"""
from __future__ import annotations

import os
from importlib import metadata

import torch

from occlu.core.errors import InputError

from .model import OpenMoCapSolver, SolverConfig
from occlu.core.atomic import atomic_path

FORMAT = "mocap-solve-checkpoint"
VERSION = 1


def package_version() -> str:
    try:
        return metadata.version("cmu-occlu")
    except metadata.PackageNotFoundError:
        return "unknown"


def make_checkpoint(model: OpenMoCapSolver, *, marker_names, joint_names, joint_parents, reference_markers,
                    rest_offsets, training: dict | None = None, **extra) -> dict:
    sd = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    ck = {
        "format": FORMAT,
        "version": VERSION,
        "package_version": package_version(),
        "config": model.config.to_dict(),
        "marker_names": list(marker_names),
        "joint_names": list(joint_names),
        "joint_parents": [int(p) for p in joint_parents],
        "reference_markers": list(reference_markers),
        "reference_shape": (model.ref_shape * model.scale).detach().cpu().clone(),
        "rest_offsets": torch.as_tensor(rest_offsets, dtype=torch.float32),
        "normalisation": {"centroid": "median of visible markers", "scale": float(model.scale)},
        "training": dict(training or {}),
        "state_dict": sd,
    }
    ck.update(extra)
    return ck


def save_checkpoint(path, checkpoint: dict) -> None:
    """Write atomically (temporary file in the same folder, then rename)."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    with atomic_path(path, ".tmp.pt") as tmp:
        torch.save(checkpoint, tmp)


TRAINING_STATE = ("optimizer", "scheduler")


def export_for_inference(src, dst) -> dict:
    """Copy a checkpoint without its optimiser/schedule state (what `--resume` needs, not what inference needs):
    the file to ship. Everything else, the training record included, is kept."""
    ck = read_checkpoint(src)
    slim = {k: v for k, v in ck.items() if k not in TRAINING_STATE}
    save_checkpoint(dst, slim)
    return slim


def read_checkpoint(path) -> dict:
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(2, "No such file or directory", path)
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - any unreadable file is the user's
        raise InputError(path, None, f"not a mocap-solve checkpoint ({type(err).__name__})") from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise InputError(path, "format", "not a mocap-solve checkpoint")
    if int(ck.get("version", 0)) > VERSION:
        raise InputError(path, "version", f"checkpoint version {ck['version']} is newer than this program ({VERSION})")
    return ck


def model_from_checkpoint(ck: dict) -> OpenMoCapSolver:
    cfg = SolverConfig.from_dict(ck["config"])
    sd = ck["state_dict"]
    model = OpenMoCapSolver(cfg, len(ck["marker_names"]), len(ck["joint_names"]), sd["ref_idx"].tolist(),
                            ck["reference_shape"], ck["normalisation"]["scale"])
    model.load_state_dict(sd)
    model.eval()
    return model


def load_checkpoint(path, device: str | torch.device = "cpu") -> tuple[OpenMoCapSolver, dict]:
    """(model in eval mode on ``device``, the checkpoint dict)."""
    ck = read_checkpoint(path)
    return model_from_checkpoint(ck).to(device), ck
