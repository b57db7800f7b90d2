"""What ``generate --workers N`` readies once, in the fork server its worker processes are forked from
(:func:`occlu.pipeline.generate._start_pool`), instead of in every worker: the modules a job uses, the body bank's
arrays, and numba's compiler (initialised by one call of a small serial kernel: a process's first compiled call
costs a few tenths of a second). The workers inherit it all. Nothing here starts a thread — numba's thread pool
starts at the first parallel kernel, inside a worker — so forking the server stays safe.
"""
from __future__ import annotations

import numpy as np

import occlu.body.normals  # noqa: F401  (the imports are the point)
import occlu.body.posing  # noqa: F401
import occlu.body.skinning  # noqa: F401
import occlu.corruption  # noqa: F401
import occlu.formats.hdf5  # noqa: F401
import occlu.pipeline.generate  # noqa: F401
import occlu.pipeline.sequence  # noqa: F401
import occlu.visibility.numba_bvh  # noqa: F401
from occlu.body.bank import load_body
from occlu.markers.kernel import sphere_screen

load_body(0)
load_body(0, lowres=True)
sphere_screen(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1), 0.0)
