"""torch's intra-op thread count, set for a while and restored.

The solver's network is small (d_model 64, 87 tokens a frame): on a CPU torch spreads one of its operators over two
cores poorly, and whole chunks of frames side by side, each with one torch thread, do better (inference in
:func:`solver.infer.solve`, training steps in :func:`solver.train.side_by_side_backward`). The kinematic fit sets its
own thread count the same way.
"""
from __future__ import annotations

from contextlib import contextmanager

import torch

__all__ = ["torch_threads"]


@contextmanager
def torch_threads(n: int | None):
    """Temporarily run torch with ``n`` intra-op threads (None: unchanged); the previous count is restored on the
    way out, also after an error."""
    if n is None or n == torch.get_num_threads():
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(old)
