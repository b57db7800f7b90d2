"""What a generation worker loads once and reuses for every sequence it runs (:class:`Resources`).

The rigs (with ``--min-cameras`` applied), the marker layout, the corruption settings, the bodies a sequence
draws, their low-resolution occluder meshes (``--occluder low``), one visibility tracer per (mesh topology, rig)
and a reused vertex buffer. ``generate`` makes one per worker process; ``kl-select`` makes one per configuration
it simulates.
"""
from __future__ import annotations

import hashlib

import numpy as np

from occlu.pipeline.plan import GenerateConfig

CHUNK = 512  # frames posed and traced at a time (bounds memory: 512 x 13k vertices x 12 B = 80 MB)
MAX_TRACERS = 16  # visibility tracers kept (a tree is ~1 MB)
#: ``--occluder low``: the low-res mesh is pushed out along its normals by this much (metres) before tracing. The
#: decimated surface lies inside the full one in creases and on curved parts, so unpushed it lets through rays the
#: full body stops (inner elbows against the torso); more than this and it starts hiding markers that sit on the
#: skin. Chosen on every 4th CMU take, measured on all (docs/generate.md, "Occluder level of detail").
LOWRES_INFLATE_M = 0.002


class Resources:
    """What a worker loads once: rigs, marker layout, bodies (+ their visibility tracers), a vertex buffer."""

    def __init__(self, config: GenerateConfig, rig_paths: dict[str, str]):
        from occlu.cameras.rig import load_rig
        from occlu.corruption import CorruptionConfig
        from occlu.markers.layout import load_layout

        self.config = config
        self.rigs = {name: load_rig(path) for name, path in rig_paths.items()}
        if config.min_cameras is not None:
            for rig in self.rigs.values():
                rig.min_cameras = config.min_cameras
        from occlu.visibility.physical import SimParams

        #: the physical model (issue 14); the original centre ray without flicker when none is configured
        self.sim = SimParams.from_dict(config.sim_params, "--sim-params") if config.sim_params else SimParams()
        if self.sim.min_marker_px is not None:
            for rig in self.rigs.values():
                for cam in rig.cameras:
                    cam.min_marker_px = float(self.sim.min_marker_px)
        #: 2D blob merge distance: --merge-px, else the physical model's
        self.merge_px = config.merge_px if config.merge_px is not None else self.sim.merge_px
        self.layout = load_layout(config.marker_layout)
        self.corruption = CorruptionConfig.from_dict(config.corruption, "--corruption")
        self._tracers: dict[tuple, object] = {}
        self._buffer = np.empty((0, 0, 3), np.float32)
        self._occluders: dict = {}   # bank body name -> (hybrid occluder, push-out mask)
        self.motions: dict[str, object] = {}  # source -> Motion already read while planning (one process only)

    def vertex_buffer(self, frames: int, vertices: int) -> np.ndarray:
        """A reused (frames, vertices, 3) float32 array for the skinned chunk: allocating ~80 MB afresh for every
        chunk costs more in page faults than the skinning itself."""
        if self._buffer.shape[0] < frames or self._buffer.shape[1] != vertices:
            self._buffer = np.empty((max(frames, CHUNK), vertices, 3), np.float32)
        return self._buffer[:frames]

    def occluder(self, body):
        """The mesh that visibility rays are traced against for ``body`` and which of its vertices are pushed out
        (None: all): with ``occluder='low'`` the bank's low-resolution mesh of the same bank body (same
        skeleton, its own skin weights) with the full mesh's feet, decimated (:func:`occlu.body.lod.hybrid_occluder`:
        the low mesh has no toes); (None, None) when the full mesh is to be used (``'full'``, or a body without a
        low-res mesh: SMPL, pose blend shapes). Built once per body."""
        from occlu.body.bank import list_bodies, load_body
        from occlu.body.lod import hybrid_occluder

        if self.config.occluder != "low" or body.posedirs is not None or body.source != "anny-bank":
            return None, None
        if body.name not in list_bodies():
            return None, None
        if body.name not in self._occluders:
            self._occluders[body.name] = hybrid_occluder(body, load_body(body.name, lowres=True))
        return self._occluders[body.name]

    def body(self, rng: np.random.Generator):
        """The body of one sequence, drawn from ``rng``: from the user's SMPL model (random betas), one of the
        ``--body`` list, a bank body of the ``--body-category`` list, or any bank body."""
        from occlu.body.bank import list_bodies, load_body, sample_body

        c = self.config
        if c.smpl_model:
            from occlu.body.smpl import load_smpl_body
            betas = np.round(rng.normal(0.0, c.smpl_betas_sigma, 10), 6)
            body = load_smpl_body(c.smpl_model, betas=betas, gender=c.smpl_gender)
            body.name = "smpl-" + hashlib.sha1(betas.tobytes()).hexdigest()[:8]
            return body
        if c.bodies:
            choice = c.bodies[int(rng.integers(len(c.bodies)))]
            return load_body(int(choice) if str(choice).isdigit() else choice)
        if c.body_categories:
            return sample_body(rng, categories=list(c.body_categories))
        return load_body(int(rng.integers(len(list_bodies()))))

    def visibility(self, body, layout_name: str):
        """The visibility tracer (:class:`occlu.visibility.base.VisibilityBackend`) of a rig for a body's mesh
        topology. The numba BVH is refitted to the posed vertices every frame and an any-hit answer does not
        depend on the tree's shape, so one tree (built on the first body's rest pose) serves every body with the
        same faces — bank bodies share one topology — and the ~0.2 s build is paid once per (topology, layout)
        instead of once per sequence."""
        from occlu.visibility import make_visibility

        faces = np.ascontiguousarray(body.faces)
        key = (body.num_vertices, faces.shape, hashlib.sha1(faces.tobytes()).hexdigest(), layout_name)
        if key not in self._tracers:
            if len(self._tracers) >= MAX_TRACERS:  # keep memory bounded
                self._tracers.pop(next(iter(self._tracers)))
            self._tracers[key] = make_visibility(self.config.backend, self.rigs[layout_name], body.rest_vertices,
                                                 body.faces, model=self.sim.marker)
        return self._tracers[key]
