"""Takes that jump (solver/capture/segments.py): where they are found, and that the capture-level solve neither
smooths nor interpolates across one."""
from __future__ import annotations

import numpy as np
import pytest

from solver.capture import segments as S
from solver.capture.smoothing import smooth_positions, smooth_rotations


def _walk(t=120, m=20, fps=60.0, seed=0):
    """Markers of a body walking at 1.5 m/s with limbs swinging (up to 4 m/s), some missing."""
    rng = np.random.default_rng(seed)
    base = rng.normal(scale=0.3, size=(m, 3))
    time = np.arange(t) / fps
    pos = base[None] + np.array([1.5, 0, 0]) * time[:, None, None]
    pos += 0.3 * np.sin(2 * np.pi * 2.0 * time)[:, None, None] * rng.choice([-1, 1], size=(1, m, 1))
    vis = rng.random((t, m)) > 0.2
    return np.where(vis[..., None], pos, np.nan), vis


def test_a_whole_body_jump_starts_a_segment_and_motion_does_not():
    pos, vis = _walk()
    assert S.find_cuts(pos, vis, 60.0).size == 0
    jumped = pos.copy()
    jumped[0] += [2.0, 0.0, 0.0]                     # a reference pose 2 m away in the first frame
    jumped[70:] += [0.0, 0.8, 0.0]                   # clips joined at frame 70
    np.testing.assert_array_equal(S.find_cuts(jumped, vis, 60.0), [1, 70])
    # visible=None: finite samples count as visible
    np.testing.assert_array_equal(S.find_cuts(jumped, None, 60.0), [1, 70])


def test_a_few_jumping_markers_and_high_rate_noise_are_not_jumps():
    pos, vis = _walk(m=20)
    ghost = pos.copy()
    ghost[50, :6] += 1.0                              # 6 of 20 markers swapped or ghosted in one frame
    assert S.find_cuts(ghost, vis, 60.0).size == 0
    # 1,000 Hz with 3 mm of noise: 3 m/s of apparent speed per frame, far under the limit; 4 cm steps: above
    # 15 m/s but under the 5 cm minimum jump
    still = np.zeros((50, 10, 3)) + np.random.default_rng(1).normal(scale=0.003, size=(50, 10, 3))
    still[25:] += [0.04, 0.0, 0.0]
    assert S.find_cuts(still, None, 1000.0).size == 0


def test_empty_frames_between_two_clips_are_bridged_by_the_frame_rate():
    pos, vis = _walk()
    p = pos.copy()
    v = vis.copy()
    p[40:50], v[40:50] = np.nan, False                # 10 frames without markers
    assert S.find_cuts(p, v, 60.0).size == 0          # walking on: 0.25 m in 1/6 s
    p[50:] += [3.0, 0, 0]                              # 3 m in 1/6 s: 18 m/s
    np.testing.assert_array_equal(S.find_cuts(p, v, 60.0), [50])
    with pytest.raises(ValueError, match="fps"):
        S.find_cuts(p, v, 0.0)


def test_segment_ids_and_bounds():
    np.testing.assert_array_equal(S.segment_ids(6, np.array([2, 5])), [0, 0, 1, 1, 1, 2])
    np.testing.assert_array_equal(S.segment_ids(3, None), [0, 0, 0])
    assert S.segment_bounds(6, np.array([2, 5])) == [(0, 2), (2, 5), (5, 6)]
    assert S.segment_bounds(4, np.zeros(0, int)) == [(0, 4)]
    assert "frames 2, 5" in S.describe(np.array([2, 5]), 6) and "3 segments" in S.describe(np.array([2, 5]), 6)


def test_smoothing_keeps_each_segment_to_itself():
    x = np.concatenate([np.zeros((20, 2, 3)), np.full((20, 2, 3), 2.0)])
    sm = smooth_positions(x, 3.0, np.array([20]))
    np.testing.assert_array_equal(sm, x)               # constant within each segment: nothing leaks
    assert np.abs(smooth_positions(x, 3.0) - x).max() > 0.5
    from scipy.spatial.transform import Rotation
    r = np.concatenate([np.broadcast_to(np.eye(3), (20, 1, 3, 3)),
                        np.broadcast_to(Rotation.from_rotvec([0, 0, 2.0]).as_matrix(), (20, 1, 3, 3))])
    np.testing.assert_allclose(smooth_rotations(r, 3.0, np.array([20])), r, atol=1e-12)
    assert np.abs(smooth_rotations(r, 3.0) - r).max() > 0.1


def test_capture_solve_of_a_take_starting_with_a_reference_pose_elsewhere(tmp_path, one_torch_thread):
    """A generated take whose first frame is moved 2 m away (as the CMU takes converted to BVH start with a
    T-pose elsewhere): before the cut, frames 1-4 of such a solve were 30-186 cm off."""
    import h5py

    from occlu.core.capture import Capture
    from occlu.pipeline.generate import GenerateConfig, generate
    from solver.capture.matching import match_markers
    from solver.capture.solve import default_model_path
    from solver.capture.take import solve_take, strided_frames, summarise_take
    from solver.checkpoint import load_checkpoint

    data = tmp_path / "g.h5"
    generate(GenerateConfig(layouts=["rig8"], motions=["builtin:walk"], fps=60, window=90, seed=2), data, quiet=True)
    with h5py.File(data) as f:
        names = [str(n) for n in f.attrs["marker_names"]]
        n = int(f["sequences"]["length"][0])
        obs, vis, truth = (np.asarray(f[k][:n]) for k in ("observed", "visible", "joints"))
    obs, truth = obs.astype(np.float64), truth.astype(np.float64)
    obs[0] += [2.0, 0.0, 0.0]
    truth[0] += [2.0, 0.0, 0.0]
    cap = Capture(marker_names=names, positions=np.where(vis[..., None], obs, np.nan), visible=vis, fps=60.0,
                  source="jumped")
    model, ck = load_checkpoint(default_model_path(), "cpu")
    sol = solve_take(cap, model=model, checkpoint=ck, match=match_markers(cap, ck["marker_names"]))
    assert sol.info["cuts"] == [1]
    err = np.linalg.norm(sol.joints - truth, axis=-1).mean(1)
    assert err[1:6].max() < 2.0 * np.median(err) + 0.01, err[:8].round(3)
    assert np.median(err) < 0.05
    assert any("jumps at frame 1" in w for w in summarise_take(sol)["warnings"])
    # the network solves both sides of a jump, so no frame between two solved ones lies across it
    np.testing.assert_array_equal(strided_frames(10, 4, np.array([6])), [0, 4, 5, 6, 8, 9])


def test_classical_fills_do_not_bridge_a_gap_across_a_jump():
    from scipy.spatial.transform import Rotation

    from solver.capture.fills import by_segment, fill, fill_linear
    rng = np.random.default_rng(3)
    body = rng.normal(scale=0.15, size=(8, 3))                        # a rigid cluster of 8 markers
    t = 60
    rot = Rotation.from_rotvec(np.outer(np.linspace(0, 1.2, t), [0.2, 1.0, 0.1])).as_matrix()
    trans = np.outer(np.arange(t) / 60.0, [1.0, 0.0, 0.0])
    trans[30:] += [2.5, 0.0, 0.0]                                     # a second clip, 2.5 m along
    truth = np.einsum("tij,mj->tmi", rot, body) + trans[:, None]
    vis = np.ones((t, 8), dtype=bool)
    vis[26:35, 0] = False                                              # marker 0 missing across the jump
    pos = np.where(vis[..., None], truth, np.nan)
    cuts = S.find_cuts(pos, vis, 60.0)
    np.testing.assert_array_equal(cuts, [30])
    across = fill_linear(pos, vis)[26:35, 0]
    assert np.linalg.norm(across - truth[26:35, 0], axis=-1).max() > 0.5   # interpolated through the jump
    split = by_segment(fill_linear, pos, vis, cuts)[26:35, 0]
    assert np.isnan(split).all()                                       # linear does not extrapolate a take's edge
    out = fill(pos, vis, cuts=cuts).positions
    np.testing.assert_allclose(out[26:35, 0], truth[26:35, 0], atol=1e-6)  # the donors carry it on each side
    np.testing.assert_array_equal(out[vis], pos[vis])
