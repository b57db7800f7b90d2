"""A whole real take solved at the capture level: network prior, subject calibration, kinematic fit, classical fills,
and the per-gap choice between them (:func:`solve_take` -> :class:`TakeSolution`).

Steps:

1. The capture's labels are matched to the network's markers (:mod:`solver.capture.matching`). When too few match
   (another marker set), the network prior is not used and the summary says so.
2. With ``fill="auto"``, cross-validation holes are cut into visible stretches (:func:`solver.capture.auto.cv_holes`);
   every method below sees the take with those holes, so its error on them can be scored.
3. The network solves the take (:func:`solver.capture.solve.solve_capture`; every ``fps // 30``-th frame, at most
   every 4th, the frames between interpolated): joints, rotations and markers, the initial pose and prior of the
   fit.
4. Subject calibration and the kinematic fit (:func:`solver.capture.kinematic.solve_kinematic`): bone lengths and
   each marker's offset on the bone the layouts bind it to (unknown labels: the bone it is most rigid on), then all
   frames at once against the visible markers of the holed take (its fills of the CV holes are scored); with the
   same calibration, a second fit to every measured sample, started from the first, gives the skeleton of the
   output and the fills of the real gaps.
5. Classical fills (:mod:`solver.capture.fills`), on the take and on the holed take.
6. ``auto``: per gap, the method with the lowest CV error for that marker and gap length
   (:func:`solver.capture.auto.choose_per_gap`), each compared with the rigid fill on the holes both filled. The
   skeleton's fill competes only across gaps where the fit holds the segment
   (:func:`solver.capture.auto.mask_unsupported`). A named method (``--fill rigid`` ...) fills what it can and the
   default chain the rest.

Where the take jumps (a reference pose in its first frame, clips joined into one file: most markers faster than
15 m/s between two frames, :mod:`solver.capture.segments`), the network also solves the frames either side of each
jump, and neither the interpolation between its frames nor the fit's temporal terms reach across one; the segments
share one calibration, and the summary says where the take jumps.

Columns of the solution: the capture's own marker columns (measured samples kept bit-exact), then the network's
markers the file lacks (filled from the fitted skeleton, else the network).
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field, replace

import numpy as np
from threadpoolctl import threadpool_limits

from occlu.core.capture import Capture
from occlu.core.errors import InputError
from occlu.core.marker_names import shared_prefix
from solver.capture.segments import describe as describe_cuts
from solver.capture.segments import find_cuts, per_segment
from solver.capture.shape_prior import CONFORMING_MEDIAN_U
from solver.capture.fills import DEFAULT_CHAIN, FPS_METHODS, MEASURED, METHODS, by_segment, fill, find_gaps

#: ``--shape-prior auto``: a take whose landmarks' median discrepancy after the calibration *without* the prior
#: (measured with the check's floor) is above this is not calibrated with the prior at all, so it pays for no second
#: calibration. Measured (docs/mocap_solve.md): 5.7-28.4 on 52 generated sequences (four sets), 33.0-158.8 on the 12
#: shared real captures the solver gets a skeleton for (squat.c3d 59.9, the SFU jog 42.0); between the two, a
#: real capture only pays the second calibration, whose own check (CONFORMING_MEDIAN_U) still rejects it
PRE_CHECK_MEDIAN_U = 40.0
#: ... and whose calibration without the prior carries its markers to within this (mean visible residual on the
#: calibration frames, mm; of the seven shared real captures over PRE_CHECK_MEDIAN_U only ComplexKnee's, whose
#: skeleton residual is 13.8 mm mean against 0.5-5.4 for the others, leaves more)
PRE_CHECK_RESIDUAL_MM = 10.0

#: fill methods a user can name (`--fill`); ``auto`` chooses per gap among the others
FILL_METHODS = ("auto", "kinematic", "network", *METHODS)
#: fewer visible markers than this in the whole take: no kinematic fit, classical fills only (with a warning)
MIN_FIT_MARKERS = 6
#: run the classical fills in a second thread beside the network and the fit
THREADED_CLASSICAL = True
#: the fills --fill auto stacks into its "blend" candidate (those the take has)
BLENDED = ("kinematic", "regression", "rigid")
#: the network solves frames at least this often (Hz; every ``fps // NETWORK_HZ``-th frame, at most
#: :data:`MAX_NETWORK_STRIDE`, and the last); the frames between get its joints and markers interpolated linearly
#: and its rotations by normalised quaternion interpolation. The network is the fit's start and a soft prior,
#: smoothed over frames anyway (KinematicConfig.prior_smooth_frames), and a fill only where nothing else fills: on
#: the real captures' hold-out every 4th frame gave the same errors as every frame (benchmarks/gapfill.py; auto /
#: best classical 0.7398 vs 0.7400), on the synthetic held-out takes the same JPE / JOE (docs/mocap_solve.md)
NETWORK_HZ = 30.0
MAX_NETWORK_STRIDE = 4


@dataclass
class TakeSolution:
    """A solved take (metres, world Z-up)."""

    capture: Capture
    labels: list[str]  # per column: the file's label, or (prefix +) the model name of an appended marker
    names: list[str]  # normalised marker name per column
    positions: np.ndarray  # (T, N, 3): measured samples exact, gaps filled, NaN where nothing could fill
    measured: np.ndarray  # (T, N) the capture's visible samples (False for appended columns)
    method: np.ndarray  # (T, N) object: "measured", the fill method, or ""
    n_file_columns: int
    joints: np.ndarray | None = None  # (T, J, 3) the skeleton (fitted, else the network's)
    rotations: np.ndarray | None = None  # (T, J, 3, 3) global, relative to the rest pose
    joint_names: list[str] = field(default_factory=list)
    joint_parents: np.ndarray | None = None
    bone_offsets: np.ndarray | None = None  # (J, 3) calibrated (constant bone lengths), None: measure from joints
    skeleton_source: str = ""  # "kinematic", "network" or ""
    predicted: np.ndarray | None = None  # (T, N, 3) the skeleton's markers (residuals), NaN where none
    scores: object = None  # solver.capture.auto.Scores when fill="auto"
    warnings: list[str] = field(default_factory=list)
    info: dict = field(default_factory=dict)

    @property
    def fps(self) -> float:
        return float(self.capture.fps)

    def gap_table(self) -> list[dict]:
        """Per marker with gaps: gaps, longest (frames), missing samples, and samples filled per method."""
        rows = []
        gaps = find_gaps(self.measured)
        by = {}
        for g in gaps:
            by.setdefault(g.marker, []).append(g)
        for c, gs in sorted(by.items()):
            m = self.method[:, c]
            miss = ~self.measured[:, c]
            used = {k: int(((m == k) & miss).sum()) for k in sorted(set(m[miss]))}
            rows.append({"marker": self.labels[c], "gaps": len(gs), "longest": max(g.stop - g.start for g in gs),
                         "missing": int(miss.sum()), "filled_by": used})
        return rows


def marker_bones(names: list[str]) -> dict[str, str]:
    """``{marker name: bone}`` for every landmark of the packaged marker layouts (the bone each one rides on)."""
    out = _layout_bones()
    return {n: out[n.upper()] for n in names if n.upper() in out}


@functools.lru_cache(maxsize=1)
def _layout_bones() -> dict[str, str]:
    """``{upper-case landmark name: bone}`` over the packaged marker layouts (read once per process)."""
    from occlu.markers.layout import list_marker_layouts, load_layout

    out: dict[str, str] = {}
    for layout in list_marker_layouts():
        for rule in load_layout(layout).rules:
            out.setdefault(rule.name.upper(), rule.bone)
    return out


SHAPE_PRIOR_MODES = ("off", "on", "auto")


def shape_prior_mode(value) -> str:
    """``value`` (a bool or one of :data:`SHAPE_PRIOR_MODES`) as a mode name."""
    if value is True or value is False:
        return "on" if value else "off"
    if value not in SHAPE_PRIOR_MODES:
        raise InputError(None, "--shape-prior", f"unknown mode {value!r}; choose from {', '.join(SHAPE_PRIOR_MODES)}")
    return str(value)


def solve_take(capture: Capture, *, model=None, checkpoint: dict | None = None, match=None, fill_method: str = "auto",
               seed: int = 0, device=None, batch_size: int = 256, progress: bool = False,
               kinematic: bool = True, kinematic_config=None, static: Capture | None = None,
               precision: str | None = None, shape_prior: bool | str | None = None) -> TakeSolution:
    """Solve ``capture`` (see the module docstring). ``model``/``checkpoint``: the network (None: classical fills
    only); ``match``: its :class:`~solver.capture.matching.MarkerMatch` (None: the network is not used);
    ``precision``: the network's number format (:func:`solver.infer.solve`; None: the model as it is, fp32);
    ``shape_prior``: the body-bank shape prior of the calibration, ``"on"`` / ``True``, ``"auto"`` (kept where the
    take's landmarks conform to it) or ``"off"`` / ``False`` (:mod:`solver.capture.shape_prior`; None: as
    ``kinematic_config`` says)."""
    if shape_prior is not None:
        from solver.capture.kinematic import KinematicConfig

        kinematic_config = replace(kinematic_config or KinematicConfig(), shape_prior=shape_prior_mode(shape_prior))
    # one BLAS thread: the classical fills run in a thread beside the fit, and OpenBLAS's own threads would contend
    # with the other branch for the cores (squat.c3d, whole solve: 5.4-6.0 s -> 4.7-5.4 s)
    with threadpool_limits(limits=1, user_api="blas"):
        return _solve_take(capture, model=model, checkpoint=checkpoint, match=match, fill_method=fill_method,
                           seed=seed, device=device, batch_size=batch_size, progress=progress, kinematic=kinematic,
                           kinematic_config=kinematic_config, static=static, precision=precision)


def _solve_take(capture: Capture, *, model=None, checkpoint: dict | None = None, match=None,
                fill_method: str = "auto", seed: int = 0, device=None, batch_size: int = 256, progress: bool = False,
                kinematic: bool = True, kinematic_config=None, static: Capture | None = None,
                precision: str | None = None) -> TakeSolution:
    from solver.capture.auto import (anchor_to_edges, blend, choose_per_gap, cv_holes, defer_to_skeleton,
                                     mask_unsupported, score_methods, stack_weights)

    if fill_method not in FILL_METHODS:
        raise InputError(None, "--fill", f"unknown method {fill_method!r}; choose from {', '.join(FILL_METHODS)}")
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    pos = np.asarray(capture.positions, dtype=np.float64)
    vis = np.asarray(capture.visible, dtype=bool) & np.isfinite(pos).all(-1)
    t, n_file = vis.shape
    if not vis.any():
        raise InputError(capture.source, "markers", "no marker is visible in any frame: nothing to solve")
    warns: list[str] = []
    use_net = model is not None and match is not None
    # where the take jumps (a reference pose, joined clips): nothing is smoothed or interpolated across
    cuts = find_cuts(pos, vis, capture.fps)
    if len(cuts):
        warns.append(describe_cuts(cuts, t))

    # columns: the file's, then the network's markers the file lacks
    labels, names = list(capture.labels), list(capture.marker_names)
    absent = []
    if use_net:
        absent = [i for i, c in enumerate(match.column) if c < 0]
        pre = shared_prefix(capture.labels)
        labels += [pre + match.model_names[i] for i in absent]
        names += [match.model_names[i] for i in absent]
    n = len(labels)

    rng = np.random.default_rng(seed)
    hidden = cv_holes(vis, capture.fps, rng) if fill_method == "auto" else np.zeros_like(vis)
    vis_cv = vis & ~hidden
    pos_cv = np.where(vis_cv[..., None], pos, np.nan)

    # network
    net_markers = np.full((t, n, 3), np.nan)
    joints = rots = None
    joint_names, parents = [], None
    if use_net:
        from solver.capture.solve import solve_capture

        s0 = time.perf_counter()
        keep = strided_frames(t, network_stride(capture.fps), cuts)
        cap_cv = replace(capture, positions=pos_cv[keep], visible=vis_cv[keep])
        solved = solve_capture(model, checkpoint, cap_cv, match, device=device, batch_size=batch_size,
                               progress=progress, precision=precision)
        timings["network_s"] = time.perf_counter() - s0
        net_m, joints, rots = interpolate_frames(keep, t, solved.markers, solved.joints, solved.joint_rotations)
        for i, c in enumerate(match.column):
            if c >= 0:
                net_markers[:, c] = net_m[:, i]
        for k, i in enumerate(absent):
            net_markers[:, n_file + k] = net_m[:, i]
        joint_names, parents = list(solved.joint_names), np.asarray(solved.joint_parents)

    # no network: a first pose from the labels the marker layouts know (Plug-in Gait, CMU 41, ...)
    init = None
    want_fit = kinematic and fill_method in ("auto", "kinematic")
    if not use_net and want_fit:
        from solver.capture.initpose import initial_pose

        s0 = time.perf_counter()
        init = initial_pose(pos_cv, vis_cv, names)
        if init is not None:
            joints, rots, joint_names, parents = init.joints, init.rotations, init.joint_names, init.parents
        timings["initial_pose_s"] = time.perf_counter() - s0
    if not use_net:
        how = "the capture's labels do not match its marker set" if model is not None else "no model"
        warns.append(f"the network prior was not used ({how}); " + (
            "skeleton from the marker layouts' labels, fitted to the markers" if init is not None else
            "too few labels the marker layouts know for a skeleton: classical fills only"))

    # classical fills (file columns only): in a second thread while the fit runs on one thread (numpy
    # and torch release the GIL in their kernels; beside the network, which uses every core, it gained nothing)
    classical = None
    if THREADED_CLASSICAL and (use_net or init is not None) and want_fit:
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(max_workers=1)
        classical = pool.submit(_classical_fills, fill_method, pos, vis, pos_cv, vis_cv, hidden, n, capture.fps,
                                cuts)
        pool.shutdown(wait=False)

    # kinematic fit
    fit = fit_real = None  # the fit to the holed take (CV scores) and to every measured sample (output)
    shape_info = None  # the body-shape prior's layout and landmarks, where the calibration used it
    info_masked = None
    seen = int((vis_cv.sum(0) > 0).sum())
    if (use_net or init is not None) and want_fit:
        if seen < MIN_FIT_MARKERS:
            warns.append(f"only {seen} markers are ever visible: too few for a kinematic fit; classical fills only")
        else:
            from solver.capture.kinematic import (KinematicConfig, calibrate, fit_take, marker_bone_indices,
                                                  torch_threads)

            s0 = time.perf_counter()
            bones = marker_bone_indices(marker_bones(names), names, joint_names)
            obs, v = _widen(pos_cv, n), _widen_mask(vis_cv, n)
            trial = _static_trial(static, capture, names, model if use_net else None, checkpoint, device,
                                  batch_size, precision) if static is not None else None
            cfg = kinematic_config or KinematicConfig()
            inner = replace(cfg, threads=None)  # set once here: the two fits below may run side by side
            shape = check = None
            mode = shape_prior_mode(cfg.shape_prior)
            if mode != "off":
                from solver.capture.shape_prior import gaussian

                shape = gaussian(joint_names, names, bones, floor=cfg.shape_floor, bone_floor=cfg.shape_bone_floor,
                                 layout_names=names[:n_file])
                if shape is None:
                    warns.append("the shape prior was not used: the skeleton is not the body bank's")
                else:
                    # the conformity check measures with the floor its threshold was measured at
                    check = shape if cfg.shape_check_floor == cfg.shape_floor else \
                        gaussian(joint_names, names, bones, floor=cfg.shape_check_floor,
                                 bone_floor=cfg.shape_bone_floor, layout_names=names[:n_file])
                    shape_info = {"mode": mode, "layout": shape.layout, "used": True,
                                  "landmarks": int(shape.has[shape.n_joints:].sum())}
            calib = functools.partial(calibrate, obs, v, bones, parents, joints, rots,
                                      init_markers=net_markers if use_net else None, static=trial, config=inner,
                                      cuts=cuts)
            # with a body model the calibration and fit lean less on the network's rotations
            with_prior = replace(inner, sigma_rot_sparse=cfg.sigma_rot_sparse_shape)
            with torch_threads(cfg.threads):
                if shape is not None and mode == "auto":
                    # first as without the prior; a take whose landmarks are far from the prior's even then keeps
                    # that calibration (no second one to pay for: every shared real capture), the others are
                    # calibrated with the prior and keep it if they conform after it
                    cal = calib(shape_check=check)
                    u0 = cal.info.get("shape_median_u")
                    rounds = cal.info.get("rounds_visible_mm") or [np.inf]
                    shape_info["median_u_without"] = u0
                    shape_info["used"] = False
                    # a calibration that does not carry its markers (a short or sparse take) says little about
                    # where its landmarks are: those are calibrated with the prior whatever their discrepancy
                    if u0 is not None and (u0 <= PRE_CHECK_MEDIAN_U or not rounds[-1] <= PRE_CHECK_RESIDUAL_MM):
                        cal1 = calib(shape=shape, shape_check=check, config=with_prior)
                        u = cal1.info.get("shape_median_u")
                        shape_info["median_u"] = u
                        if u is not None and u <= CONFORMING_MEDIAN_U:
                            cal, shape_info["used"] = cal1, True
                else:
                    cal = calib(shape=shape, shape_check=check, config=inner if shape is None else with_prior)
                    if shape is not None:
                        shape_info["median_u"] = cal.info.get("shape_median_u")
                fit_cfg = with_prior if shape_info is not None and shape_info.get("used") else inner
                if hidden.any():
                    # the fit to the holed take scores the CV holes; the real gaps and the output skeleton come
                    # from a second fit, to every measured sample, with the same calibration (on the hold-out
                    # better than reusing the holed fit: basketball, runs of 60-240 frames, 8.8 -> 7.5 mm),
                    # started from the first (the two differ only where the CV holes hid samples)
                    fit = fit_take(obs, v, parents, joints, rots, cal, fps=capture.fps, config=fit_cfg, cuts=cuts)
                    fit_real = fit_take(_widen(pos, n), _widen_mask(vis, n), parents, joints, rots, cal,
                                        fps=capture.fps, config=fit_cfg, warm=fit, cuts=cuts)
                else:
                    fit = fit_real = fit_take(obs, v, parents, joints, rots, cal, fps=capture.fps, config=fit_cfg,
                                              cuts=cuts)
            fit.info["calibration_seconds"] = cal.info["seconds"]
            timings["kinematic_s"] = time.perf_counter() - s0

    cand_real, cand_cv, timings["classical_s"] = classical.result() if classical is not None else \
        _classical_fills(fill_method, pos, vis, pos_cv, vis_cv, hidden, n, capture.fps, cuts)
    if fit is not None:
        # the skeleton's markers, joined to the measured samples at each gap's edges
        cand_cv["kinematic"] = per_segment(anchor_to_edges, cuts, fit.markers, _widen(pos_cv, n),
                                           _widen_mask(vis_cv, n))
        cand_real["kinematic"] = per_segment(anchor_to_edges, cuts, fit_real.markers, _widen(pos, n),
                                             _widen_mask(vis, n)) \
            if hidden.any() else cand_cv["kinematic"]
        if fill_method == "auto":
            # per gap: only where the fit holds the segment (its residual on the neighbouring visible markers)
            kb, kp = fit.calibration.marker_bones, parents
            cand_cv["kinematic"], _ = mask_unsupported(cand_cv["kinematic"], _widen(pos_cv, n),
                                                       _widen_mask(vis_cv, n), fit.markers, kb, kp)
            cand_real["kinematic"], n_masked = mask_unsupported(cand_real["kinematic"], _widen(pos, n),
                                                                _widen_mask(vis, n), fit_real.markers, kb, kp)
            info_masked = n_masked
    if use_net:
        cand_cv["network"] = per_segment(anchor_to_edges, cuts, net_markers, _widen(pos_cv, n),
                                         _widen_mask(vis_cv, n))
        cand_real["network"] = per_segment(anchor_to_edges, cuts, net_markers, _widen(pos, n), _widen_mask(vis, n)) \
            if hidden.any() else cand_cv["network"]

    measured = np.zeros((t, n), dtype=bool)
    measured[:, :n_file] = vis
    sol_info_blend = None
    sol_deferred = None
    full_pos = np.full((t, n, 3), np.nan)
    full_pos[:, :n_file] = pos
    scores = None
    if fill_method == "auto":
        hid = np.zeros((t, n), dtype=bool)
        hid[:, :n_file] = hidden
        mixed = [m for m in BLENDED if m in cand_cv]
        if len(mixed) >= 2:
            # the best-founded fills stacked: least-squares weights per gap-length class from the CV holes
            w = stack_weights([cand_cv[m] for m in mixed], full_pos, hid, capture.fps)
            cand_cv["blend"] = blend([cand_cv[m] for m in mixed], _widen_mask(vis_cv, n), w, capture.fps)
            cand_real["blend"] = blend([cand_real[m] for m in mixed], measured, w, capture.fps)
            sol_info_blend = {m: [float(x) for x in w[:, k]] for k, m in enumerate(mixed)}
        order = [m for m in ("blend", "kinematic", "regression", "rigid", "spline", "pattern", "network",
                             "linear") if m in cand_real]
        cand_real = {m: cand_real[m] for m in order}
        cand_cv = {m: cand_cv[m] for m in order}
        scores = score_methods(cand_cv, full_pos, hid, capture.fps)
        auto = choose_per_gap(full_pos, measured, cand_real, scores, capture.fps)
        if "kinematic" in cand_real:
            sol_deferred = defer_to_skeleton(auto, cand_real["kinematic"], measured)
        out, method = auto.positions, auto.method
    else:
        out = np.where(measured[..., None], full_pos, np.nan)
        method = np.where(measured, MEASURED, "").astype(object)
        first = cand_real.get(fill_method)
        if first is None:
            warns.append(f"--fill {fill_method}: not available for this capture (no skeleton or no network prior); "
                         "the default chain fills instead")
        else:
            new = ~measured & np.isfinite(first).all(-1)
            out[new], method[new] = first[new], fill_method
        rest = fill(np.where(np.isfinite(out).all(-1)[..., None], out, np.nan)[:, :n_file],
                    np.isfinite(out).all(-1)[:, :n_file], methods=DEFAULT_CHAIN, fps=capture.fps, cuts=cuts)
        new = np.zeros((t, n), dtype=bool)
        new[:, :n_file] = ~np.isfinite(out[:, :n_file]).all(-1) & rest.filled
        out[:, :n_file][new[:, :n_file]] = rest.positions[new[:, :n_file]]
        method[:, :n_file][new[:, :n_file]] = rest.method[new[:, :n_file]]
        # appended columns: the skeleton's markers
        for k in range(n_file, n):
            src = fit_real.markers if fit_real is not None else net_markers
            ok = np.isfinite(src[:, k]).all(-1)
            out[ok, k], method[ok, k] = src[ok, k], ("kinematic" if fit is not None else "network")
    out[measured] = full_pos[measured]  # bit-exact, whatever happened above

    sol = TakeSolution(capture, labels, names, out, measured, method, n_file, warnings=warns)
    if fit is not None:
        sol.joints, sol.rotations, sol.bone_offsets, sol.skeleton_source = (fit_real.joints, fit_real.rotations,
                                                                             fit.calibration.offsets, "kinematic")
        sol.predicted = fit_real.markers
        sol.info["calibration"] = {"seconds": fit.info.get("calibration_seconds"),
                                   "fit_seconds": fit.info.get("fit_seconds"),
                                   "refit_seconds": fit_real.info.get("fit_seconds") if fit_real is not fit else 0.0,
                                   "shape_prior": shape_info}
    elif use_net:
        sol.joints, sol.rotations, sol.skeleton_source = joints, rots, "network"
        sol.predicted = net_markers
    sol.joint_names, sol.joint_parents = joint_names, parents
    sol.scores = scores
    timings["total_s"] = time.perf_counter() - t0
    if sol_info_blend is not None:
        sol.info["blend_weights"] = sol_info_blend
    if info_masked is not None:
        sol.info["kinematic_gaps_unsupported"] = info_masked
    if sol_deferred is not None:
        sol.info["gaps_deferred_to_skeleton"] = sol_deferred
    sol.info.update({"timings": timings, "cv_hidden_samples": int(hidden.sum()), "network": use_net,
                     "fill": fill_method, "cuts": [int(c) for c in cuts]})
    if use_net:
        sol.info["matched"] = [int(match.n_matched), len(match.model_names)]
    return sol


def network_stride(fps: float) -> int:
    """Every how many frames the network solves a take at ``fps`` (see :data:`NETWORK_HZ`)."""
    return int(min(MAX_NETWORK_STRIDE, max(1, np.floor(float(fps) / NETWORK_HZ + 1e-9))))


def strided_frames(t: int, stride: int, cuts: np.ndarray | None = None) -> np.ndarray:
    """Every ``stride``-th frame of ``t``, the last one, and the frames either side of each of ``cuts`` (frames
    where the take jumps: the frames between two of these are then never interpolated across a jump)."""
    if not t:
        return np.zeros(0, int)
    parts = [np.arange(0, t, max(1, int(stride))), [t - 1]]
    if cuts is not None and len(cuts):
        c = np.asarray(cuts, dtype=np.int64)
        parts += [c[(c > 0) & (c < t)], c[(c > 0) & (c < t)] - 1]
    return np.unique(np.concatenate(parts).astype(np.int64))


def interpolate_frames(keep: np.ndarray, t: int, points: np.ndarray, joints: np.ndarray, rotations: np.ndarray):
    """Per-frame values at frames ``keep`` (sorted, first 0 and last t - 1) brought to all ``t`` frames: points
    (K, P, 3) and joints (K, J, 3) linearly, rotations (K, J, 3, 3) by normalised quaternion interpolation (the
    shorter way round). Rows at ``keep`` are returned as given."""
    from scipy.spatial.transform import Rotation

    if len(keep) == t:
        return points, joints, rotations
    hi = np.clip(np.searchsorted(keep, np.arange(t)), 1, len(keep) - 1)
    lo = hi - 1
    a = ((np.arange(t) - keep[lo]) / (keep[hi] - keep[lo]).astype(np.float64))

    def lerp(x):
        w = a.reshape((-1,) + (1,) * (x.ndim - 1))
        return (1.0 - w) * x[lo] + w * x[hi]

    j = rotations.shape[1]
    q = Rotation.from_matrix(rotations.reshape(-1, 3, 3)).as_quat().reshape(len(keep), j, 4)
    q0, q1 = q[lo], q[hi]
    q1 = np.where((np.einsum("tjk,tjk->tj", q0, q1) < 0)[..., None], -q1, q1)
    qi = (1.0 - a)[:, None, None] * q0 + a[:, None, None] * q1
    rot = Rotation.from_quat(qi.reshape(-1, 4)).as_matrix().reshape(t, j, 3, 3)
    at = np.zeros(t, dtype=bool)
    at[keep] = True
    rot[at] = rotations
    return lerp(points), lerp(joints), rot


def _classical_fills(fill_method: str, pos, vis, pos_cv, vis_cv, hidden, n: int, fps: float, cuts=None):
    """The classical candidates of :func:`solve_take` on the take and on the holed take (each segment between
    ``cuts`` on its own), and the seconds taken."""
    s0 = time.perf_counter()
    classical = list(DEFAULT_CHAIN) if fill_method == "auto" else ([fill_method] if fill_method in METHODS else [])
    cand_real, cand_cv = {}, {}
    for m in classical:
        kw = {"fps": fps} if m in FPS_METHODS else {}
        cand_real[m] = _widen(by_segment(METHODS[m], pos, vis, cuts, **kw), n)
        if not hidden.any():
            cand_cv[m] = cand_real[m]
        elif m == "regression":
            # the holed take's fill is only scored on the holes: its other gaps (the take's own) are left out
            cand_cv[m] = _widen(per_segment(lambda p, v, h: METHODS[m](p, v, only=h, **kw), cuts,
                                            pos_cv, vis_cv, hidden), n)
        else:
            cand_cv[m] = _widen(by_segment(METHODS[m], pos_cv, vis_cv, cuts, **kw), n)
    return cand_real, cand_cv, time.perf_counter() - s0


def _static_trial(static: Capture, capture: Capture, names: list[str], model, checkpoint, device, batch_size,
                  precision=None):
    """The static (calibration) trial in the motion trial's column order, with the network's pose for it (without
    a network, ``model`` None: the first pose from its labels, :func:`solver.capture.initpose.initial_pose`)."""
    from solver.capture.kinematic import StaticTrial
    from solver.capture.matching import match_markers
    from solver.capture.solve import solve_capture

    col = {n.upper(): i for i, n in enumerate(static.marker_names)}
    shared = [n for n in names if n.upper() in col]
    missing = [lab for lab, n in zip(capture.labels, capture.marker_names) if n.upper() not in col]
    if len(shared) < max(3, len(capture.marker_names) // 2):
        raise InputError(static.source, "marker labels",
                         f"the static trial shares only {len(shared)} of the motion trial's "
                         f"{len(capture.marker_names)} markers (missing: {', '.join(missing[:12])}"
                         f"{' ...' if len(missing) > 12 else ''})")
    t = static.n_frames
    obs = np.full((t, len(names), 3), np.nan)
    vis = np.zeros((t, len(names)), dtype=bool)
    for k, n in enumerate(names):
        c = col.get(n.upper())
        if c is not None:
            obs[:, k] = static.positions[:, c]
            vis[:, k] = static.visible[:, c] & np.isfinite(static.positions[:, c]).all(-1)
    if model is None:  # no network prior: the static trial's first pose from its labels too
        from solver.capture.initpose import initial_pose

        init = initial_pose(obs, vis, names)
        if init is None:
            raise InputError(static.source, "marker labels", "the static trial has too few labels the marker "
                             "layouts know for a skeleton")
        return StaticTrial(obs, vis, init.joints, init.rotations)
    s_match = match_markers(static, checkpoint["marker_names"])
    s_solved = solve_capture(model, checkpoint, static, s_match, device=device, batch_size=batch_size,
                             precision=precision)
    return StaticTrial(obs, vis, s_solved.joints, s_solved.joint_rotations)


def _widen(a: np.ndarray, n: int) -> np.ndarray:
    """(T, n_file, 3) -> (T, n, 3) with NaN columns appended."""
    if a.shape[1] == n:
        return a
    out = np.full((a.shape[0], n, 3), np.nan)
    out[:, : a.shape[1]] = a
    return out


def _widen_mask(a: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros((a.shape[0], n), dtype=bool)
    out[:, : a.shape[1]] = a
    return out


def summarise_take(sol: TakeSolution) -> dict:
    """Frames, gaps and how they were filled, the skeleton's residual on measured samples (mm), warnings."""
    meas = sol.measured
    miss = ~meas
    miss[:, sol.n_file_columns:] = True
    filled = miss & np.isfinite(sol.positions).all(-1)
    by_method = {k: int(((sol.method == k) & miss).sum()) for k in sorted(set(sol.method[miss])) if k}
    res = {}
    if sol.predicted is not None:
        e = np.linalg.norm(sol.predicted - np.where(meas[..., None], sol.positions, np.nan), axis=-1)[meas] * 1000.0
        e = e[np.isfinite(e)]
        if e.size:
            res = {"residual_mm_mean": float(e.mean()), "residual_mm_median": float(np.median(e)),
                   "residual_mm_p95": float(np.percentile(e, 95))}
    out = {"frames": int(meas.shape[0]), "fps": sol.fps, "markers": sol.n_file_columns,
           "appended_markers": sol.labels[sol.n_file_columns:], "gap_samples": int(miss.sum()),
           "filled_samples": int(filled.sum()), "filled_fraction": float(filled.sum()) / max(1, int(miss.sum())),
           "filled_by": by_method, "skeleton": sol.skeleton_source or "none", "network_prior": bool(sol.info.get(
               "network")), "fill": sol.info.get("fill"), "warnings": list(sol.warnings),
           "gaps": sol.gap_table(), "seconds": sol.info.get("timings", {}).get("total_s"),
           "network_markers_matched": sol.info.get("matched"),
           "shape_prior": (sol.info.get("calibration") or {}).get("shape_prior")}
    if sol.scores is not None:
        out["cv_error_mm"] = sol.scores.mean_mm()
    out.update(res)
    return out


def format_take_summary(s: dict, max_rows: int = 60) -> str:
    """The summary as text: one paragraph, then the per-marker gap table."""
    lines = [f"frames: {s['frames']} at {s['fps']:g} Hz; markers: {s['markers']}"
             + (f" (+{len(s['appended_markers'])} the file lacks, from the skeleton)" if s["appended_markers"] else "")]
    by = ", ".join(f"{k} {v}" for k, v in sorted(s["filled_by"].items(), key=lambda kv: -kv[1]))
    lines.append(f"gaps filled: {100 * s['filled_fraction']:.1f} % of {s['gap_samples']} missing samples"
                 + (f" ({by})" if by else ""))
    matched = s.get("network_markers_matched")
    lines.append(f"skeleton: {s['skeleton']}; network prior: "
                 + (f"used (markers matched: {matched[0]} of {matched[1]})" if s["network_prior"] and matched
                    else "not used") + f"; fill: {s['fill']}")
    if s.get("shape_prior"):
        sp = s["shape_prior"]
        u = f"median discrepancy {sp['median_u']:.1f}" if sp.get("median_u") is not None else "no landmark"
        if not sp.get("used", True):
            if sp.get("median_u") is None and sp.get("median_u_without") is not None:
                u = (f"median discrepancy {sp['median_u_without']:.1f} without the prior, over "
                     f"{PRE_CHECK_MEDIAN_U:g}; conforming")
            else:
                u += ", conforming"
            lines.append(f"calibration: without the body-shape prior (--shape-prior auto): this take's markers sit "
                         f"elsewhere than layout {sp['layout']} places them ({u} <= {CONFORMING_MEDIAN_U:g})")
        else:
            lines.append("calibration: body-shape prior from the bank, " + (
                f"layout {sp['layout']} ({sp['landmarks']} landmarks, {u})" if sp["landmarks"] else
                "bone lengths only (no packaged layout names these labels)"))
    if "residual_mm_mean" in s:
        lines.append(f"residual, skeleton vs measured markers: mean {s['residual_mm_mean']:.1f} mm, median "
                     f"{s['residual_mm_median']:.1f} mm, 95 % {s['residual_mm_p95']:.1f} mm")
    if s.get("cv_error_mm"):
        lines.append("cross-validated fill error (mm): " + ", ".join(
            f"{k} {v:.1f}" for k, v in s["cv_error_mm"].items() if np.isfinite(v)))
    for w in s["warnings"]:
        lines.append(f"warning: {w}")
    if s["gaps"]:
        lines.append("")
        lines.append(f"{'marker':<24} {'gaps':>5} {'longest':>8} {'missing':>8}  filled by")
        for r in s["gaps"][:max_rows]:
            used = ", ".join(f"{k} {v}" for k, v in sorted(r["filled_by"].items(), key=lambda kv: -kv[1]))
            lines.append(f"{r['marker']:<24} {r['gaps']:>5} {r['longest']:>8} {r['missing']:>8}  {used}")
        if len(s["gaps"]) > max_rows:
            lines.append(f"... {len(s['gaps']) - max_rows} more markers with gaps (see --summary JSON)")
    return "\n".join(lines)
