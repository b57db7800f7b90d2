"""Running a trained solver on marker data: batched, CPU or CUDA."""
from __future__ import annotations

import numpy as np
import torch
from tqdm import tqdm

from .model import OpenMoCapSolver

#: frames per forward pass on a CPU, per torch thread. The network is small (d_model 64, 87 tokens a frame), so its
#: speed there is memory traffic: at 128 frames a thread a block's activations (128 x 87 x 192 floats for the
#: attention input) stay in the caches, at 2,048 they do not (benchmarks/inference_dtype.py, docs/model_card.md
#: "Speed of solve": best at 128 with 1 thread, at 256 with 2). Frames are independent, so the chunk changes the
#: results only by float rounding.
CPU_CHUNK = 128


def cpu_chunk() -> int:
    """Frames per forward pass on a CPU: :data:`CPU_CHUNK` per torch thread."""
    return CPU_CHUNK * max(1, torch.get_num_threads())


def pick_device(device: str | None = None) -> torch.device:
    """``None``/"auto": CUDA when available, else CPU."""
    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


@torch.inference_mode()
def solve(model: OpenMoCapSolver, observed: np.ndarray, visible: np.ndarray | None = None, batch_size: int = 2048,
          device: str | torch.device | None = None, progress: bool = False, chunk: int | None = None
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """observed (T, M, 3) metres, Z-up, NaN where missing; visible (T, M) bool (default: finite points).

    Returns ``joints`` (T, J, 3), ``joint_rotations`` (T, J, 3, 3) global, ``markers`` (T, M, 3) completed and
    corrected, all float32 numpy. The model is moved to ``device`` (default: the model's own device).
    ``chunk``: frames per forward pass (default: ``batch_size`` on a GPU, at most :func:`cpu_chunk` on a CPU).
    """
    observed = np.asarray(observed, dtype=np.float32)
    if observed.ndim != 3 or observed.shape[1:] != (model.n_markers, 3):
        raise ValueError(f"observed must be (T, {model.n_markers}, 3), got {observed.shape}")
    finite = np.isfinite(observed).all(-1)
    visible = finite if visible is None else (np.asarray(visible, dtype=bool) & finite)
    dev = next(model.parameters()).device if device is None else pick_device(device)
    model = model.to(dev)
    was_training = model.training
    model.eval()
    t = len(observed)
    if chunk is None:
        chunk = batch_size if dev.type != "cpu" else min(batch_size, cpu_chunk())
    step = max(1, int(chunk))
    joints = np.empty((t, model.n_joints, 3), np.float32)
    rots = np.empty((t, model.n_joints, 3, 3), np.float32)
    markers = np.empty((t, model.n_markers, 3), np.float32)
    for s in tqdm(range(0, t, step), disable=not progress, desc="solve", unit="batch"):
        o = torch.from_numpy(observed[s:s + step]).to(dev)
        v = torch.from_numpy(visible[s:s + step]).to(dev)
        out = model(o, v)
        joints[s:s + step] = out["joints"].float().cpu().numpy()
        rots[s:s + step] = out["rotations"].float().cpu().numpy()
        markers[s:s + step] = out["markers"].float().cpu().numpy()
    model.train(was_training)
    return joints, rots, markers
