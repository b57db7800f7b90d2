"""Running a trained solver on marker data: batched, CPU or CUDA."""
from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from functools import lru_cache

import numpy as np
import torch
from tqdm import tqdm

from .context import frame_offsets, gather
from .model import OpenMoCapSolver
from .threads import torch_threads

#: frames per forward pass on a CPU. The network is small (d_model 64, 87 tokens a frame), so its speed there is
#: memory traffic: at 128 frames a block's activations (128 x 87 x 192 floats for the attention input) stay in the
#: caches, at 2,048 they do not (benchmarks/inference_dtype.py, docs/model_card.md "Speed of solve"). Frames are
#: independent, so the chunk changes the results only by float rounding.
CPU_CHUNK = 128
#: serialises the CPU passes that run chunks side by side: they set torch's intra-op threads to 1 while they run
_PARALLEL = threading.Lock()


#: number formats of :func:`solve`: "fp32", or "bf16" for the transformer blocks (torch.autocast; the robust
#: centroid, the SVD/Procrustes alignment and the 6D rotation head stay fp32). bf16 pays on a CPU with native bf16
#: units (AVX512_BF16, AMX) and on GPUs; elsewhere torch emulates it, several times slower (docs/model_card.md,
#: "Number format on this CPU"). "auto": bf16 where :func:`native_bf16` says the CPU has them, on CUDA when the
#: GPU supports it, else fp32.
PRECISIONS = ("fp32", "bf16", "auto")


@lru_cache(maxsize=1)
def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags as the kernel reports them (/proc/cpuinfo, read once; empty where it cannot be
    read)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def native_bf16() -> bool:
    """Whether this CPU computes bf16 natively (AVX512_BF16 or AMX-BF16)."""
    return bool(cpu_flags() & {"avx512_bf16", "amx_bf16"})


def resolve_precision(precision: str, device: torch.device) -> str:
    """"fp32" or "bf16" for ``precision`` (one of :data:`PRECISIONS`) on ``device``."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision != "auto":
        return precision
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if device.type == "cpu" and native_bf16() else "fp32"


def set_block_precision(model: OpenMoCapSolver, precision: str) -> None:
    """Run ``model``'s transformer stacks in ``precision`` ("fp32" or "bf16") from now on."""
    for s in _stacks(model):
        s.compute_dtype = torch.bfloat16 if precision == "bf16" else None


def _stacks(model: OpenMoCapSolver) -> list:
    return [m for m in (getattr(model, "pos_net", None), getattr(model, "rot_net", None)) if m is not None]


@contextmanager
def block_precision(model: OpenMoCapSolver, precision: str | None):
    """Run ``model``'s transformer stacks in ``precision`` ("fp32" or "bf16") inside the block (None: as they
    are)."""
    if precision is None:
        yield
        return
    stacks = _stacks(model)
    before = [s.compute_dtype for s in stacks]
    set_block_precision(model, precision)
    try:
        yield
    finally:
        for s, d in zip(stacks, before):
            s.compute_dtype = d


def cpu_chunk() -> int:
    """Frames per forward pass on a CPU: :data:`CPU_CHUNK`."""
    return CPU_CHUNK


def cpu_workers() -> int:
    """Chunks run side by side on a CPU: one per torch thread (``torch.get_num_threads()``)."""
    return max(1, torch.get_num_threads())


def pick_device(device: str | None = None) -> torch.device:
    """``None``/"auto": CUDA when available, else CPU."""
    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def solve(model: OpenMoCapSolver, observed: np.ndarray, visible: np.ndarray | None = None, batch_size: int = 2048,
          device: str | torch.device | None = None, progress: bool = False, chunk: int | None = None,
          workers: int | None = None, precision: str | None = None,
          fps: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """observed (T, M, 3) metres, Z-up, NaN where missing; visible (T, M) bool (default: finite points).

    Returns ``joints`` (T, J, 3), ``joint_rotations`` (T, J, 3, 3) global, ``markers`` (T, M, 3) completed and
    corrected, all float32 numpy. The model is moved to ``device`` (default: the model's own device).
    ``chunk``: frames per forward pass (default: ``batch_size`` on a GPU, at most :func:`cpu_chunk` on a CPU).
    ``workers``: on a CPU, chunks run side by side in this many threads, each with one torch thread (default:
    :func:`cpu_workers`, torch's thread count), torch's own thread count restored afterwards: the network's
    operators are too small for torch to spread one of them over two cores well, and whole chunks side by side do
    (docs/model_card.md, "Speed of solve"). Every chunk's numbers are the one-thread pass's, bit for bit, whatever
    ``workers`` is. On a GPU chunks run one after another. ``precision``: one of :data:`PRECISIONS`, or None
    (default) to leave the model as it is (fp32 unless the caller wraps the call in :func:`block_precision`).
    ``fps``: the frames' rate; needed by a model with temporal context (:mod:`solver.context`), which reads the
    neighbouring frames of ``observed`` (one sequence, in order); ignored by a per-frame model.
    """
    observed = np.asarray(observed, dtype=np.float32)
    if observed.ndim != 3 or observed.shape[1:] != (model.n_markers, 3):
        raise ValueError(f"observed must be (T, {model.n_markers}, 3), got {observed.shape}")
    finite = np.isfinite(observed).all(-1)
    visible = finite if visible is None else (np.asarray(visible, dtype=bool) & finite)
    steps = None
    if model.config.context:
        if fps is None:
            raise ValueError("this model reads temporal context: solve() needs the frame rate (fps)")
        steps = frame_offsets(model.config.context, float(fps))
    dev = next(model.parameters()).device if device is None else pick_device(device)
    model = model.to(dev)
    was_training = model.training
    model.eval()
    t = len(observed)
    if chunk is None:
        chunk = batch_size if dev.type != "cpu" else min(batch_size, cpu_chunk())
    step = max(1, int(chunk))
    starts = range(0, t, step)
    n_workers = 1 if dev.type != "cpu" else min(len(starts), cpu_workers() if workers is None else int(workers))
    joints = np.empty((t, model.n_joints, 3), np.float32)
    rots = np.empty((t, model.n_joints, 3, 3), np.float32)
    markers = np.empty((t, model.n_markers, 3), np.float32)

    def run(s: int) -> int:
        with torch.inference_mode():  # per thread: inference mode is thread-local
            o = torch.from_numpy(observed[s:s + step]).to(dev)
            v = torch.from_numpy(visible[s:s + step]).to(dev)
            if steps is None:
                out = model(o, v)
            else:
                co, cv = gather(observed, visible, np.arange(s, min(s + step, t)), steps)
                out = model(o, v, torch.from_numpy(co).to(dev), torch.from_numpy(cv).to(dev))
            joints[s:s + step] = out["joints"].float().cpu().numpy()
            rots[s:s + step] = out["rotations"].float().cpu().numpy()
            markers[s:s + step] = out["markers"].float().cpu().numpy()
        return min(step, t - s)

    try:
        fmt = None if precision is None else resolve_precision(precision, dev)
        with block_precision(model, fmt), tqdm(total=t, disable=not progress, desc="solve", unit="frame") as bar:
            if n_workers <= 1:
                for s in starts:
                    bar.update(run(s))
            else:
                with _PARALLEL, torch_threads(1), ThreadPoolExecutor(n_workers, thread_name_prefix="solve") as pool:
                    for n in pool.map(run, starts):
                        bar.update(n)
    finally:
        model.train(was_training)
    return joints, rots, markers
