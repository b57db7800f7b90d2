import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import solver_synth
from solver.checkpoint import load_checkpoint, make_checkpoint, save_checkpoint
from solver.infer import solve
from solver.model import OpenMoCapSolver, SolverConfig, reference_indices, solver_loss
from solver.rotations import procrustes

NAMES = sorted(solver_synth.MARKERS)


pytestmark = pytest.mark.usefixtures("one_torch_thread")

M, J = len(NAMES), len(solver_synth.JOINTS)


def _model(seed=0, **cfg):
    torch.manual_seed(seed)
    ref = reference_indices(NAMES)
    shape = torch.randn(len(ref), 3) * 0.1
    return OpenMoCapSolver(SolverConfig(d_model=32, pos_layers=2, rot_layers=1, **cfg), M, J, ref, shape, 0.4).eval()


def _frames(n=16, seed=0):
    rng = np.random.default_rng(seed)
    mk, p, g = solver_synth.sequence(n, rng)
    vis = rng.random((n, M)) > 0.3
    obs = mk.copy()
    obs[~vis] = np.nan
    return mk.astype(np.float32), obs.astype(np.float32), vis, p.astype(np.float32), g.astype(np.float32)


def test_reference_markers_by_name_and_fallback():
    idx = reference_indices(NAMES)
    assert sorted(NAMES[i] for i in idx) == sorted(["STRN", "L4", "RMWT", "LMWT", "RBWT", "RFWT", "LBWT", "LFWT"])
    assert reference_indices(["Sub:strn", "Sub:L4", "X", "RMWT"]) == [0, 1, 3]  # prefixes and case ignored
    assert reference_indices(["A", "B", "STRN", "C"]) == [0, 1, 2, 3]  # fewer than 3: every marker


@pytest.mark.parametrize("cfg", [{}, {"chain": False}, {"decouple": False}])
def test_shapes_and_occluded_values_have_no_effect(cfg):
    model = _model(**cfg)
    _, obs, vis, _, _ = _frames()
    o1 = torch.from_numpy(np.nan_to_num(obs, nan=0.0))
    o2 = o1.clone()
    v = torch.from_numpy(vis)
    o2[~v] = torch.randn(int((~v).sum()), 3) * 100  # garbage where occluded
    o3 = o1.clone()
    o3[~v] = float("nan")
    with torch.no_grad():
        a, b, c = model(o1, v), model(o2, v), model(o3, v)
    assert a["markers"].shape == (16, M, 3) and a["joints"].shape == (16, J, 3) and a["rotations"].shape == (16, J, 3, 3)
    for key in ("markers", "joints", "rotations"):
        assert torch.equal(a[key], b[key]) and torch.equal(a[key], c[key])
        assert torch.isfinite(a[key]).all()
    det = torch.det(a["rotations"])
    assert torch.allclose(det, torch.ones_like(det), atol=1e-4)


def test_alignment_recovers_synthetic_rigid_motion():
    """The model aligns predicted reference markers onto its reference shape: feed rigidly moved copies of the
    reference shape and check the alignment is the inverse motion."""
    model = _model()
    ref = model.ref_idx
    shape = model.ref_shape.double()
    rot = torch.from_numpy(Rotation.random(8, random_state=1).as_matrix())
    moved = shape @ rot.transpose(1, 2) + torch.randn(8, 1, 3, dtype=torch.float64)
    r, t = procrustes(moved, shape.expand(8, -1, -1))
    assert torch.allclose(r, rot.transpose(1, 2), atol=1e-8)
    assert torch.allclose(moved @ r.transpose(1, 2) + t[:, None], shape.expand(8, -1, -1), atol=1e-8)
    assert len(ref) == 8


def test_alignment_when_every_reference_marker_occluded():
    """The decoupled model aligns on its *predicted* reference markers, so a frame whose reference markers are all
    occluded still gets a proper rotation (and finite outputs)."""
    model = _model()
    _, obs, vis, _, _ = _frames()
    vis[:, model.ref_idx.numpy()] = False  # every reference marker occluded: alignment must still be finite
    obs[~vis] = np.nan
    with torch.no_grad():
        out = model(torch.from_numpy(obs), torch.from_numpy(vis))
    assert torch.isfinite(out["align"]).all() and torch.isfinite(out["rotations"]).all()
    eye = torch.eye(3).expand_as(out["align"])
    assert torch.allclose(out["align"].transpose(1, 2) @ out["align"], eye, atol=1e-4)
    # it is exactly the Procrustes fit of the *predicted* reference markers onto the reference shape
    ref = model.ref_idx
    r, t = procrustes(out["markers_n"][:, ref], model.ref_shape.expand(len(obs), -1, -1))
    assert torch.allclose(out["align"], r, atol=1e-5)
    moved = out["markers_n"][:, ref] @ r.transpose(1, 2) + t[:, None]
    fit = (moved - model.ref_shape).norm(dim=-1).mean()
    rand = torch.from_numpy(Rotation.random(len(obs), random_state=0).as_matrix()).float()
    worse = (out["markers_n"][:, ref] @ rand.transpose(1, 2) + t[:, None] - model.ref_shape).norm(dim=-1).mean()
    assert fit <= worse


def test_tiny_overfit_loss_falls():
    torch.manual_seed(0)
    mk, obs, vis, p, g = _frames(64, seed=2)
    c = np.nanmedian(np.where(vis[..., None], obs, np.nan), axis=1)
    shape = mk[:, reference_indices(NAMES)].mean(0)
    model = OpenMoCapSolver(SolverConfig(d_model=32, pos_layers=2, rot_layers=1), M, J, reference_indices(NAMES),
                            torch.from_numpy(shape - shape.mean(0)), float(np.sqrt(((mk - c[:, None]) ** 2).sum(-1).mean())))
    batch = {"observed": torch.from_numpy(obs), "visible": torch.from_numpy(vis), "markers": torch.from_numpy(mk),
             "shifted": torch.zeros(64, M, dtype=torch.bool), "joints": torch.from_numpy(p),
             "joint_rotations": torch.from_numpy(g)}
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(150):
        out = model(batch["observed"], batch["visible"])
        loss = solver_loss(out, batch, model.scale)
        opt.zero_grad()
        loss["total"].backward()
        opt.step()
        losses.append(float(loss["total"].detach()))
    assert losses[-1] < 0.4 * losses[0], (losses[0], losses[-1])


def test_checkpoint_round_trip_same_outputs(tmp_path):
    model = _model(seed=3)
    ck = make_checkpoint(model, marker_names=NAMES, joint_names=solver_synth.JOINTS,
                         joint_parents=solver_synth.PARENTS, reference_markers=[NAMES[i] for i in model.ref_idx],
                         rest_offsets=solver_synth.OFFSETS, training={"data": {"frames": 0}})
    path = tmp_path / "m.pt"
    save_checkpoint(path, ck)
    loaded, ck2 = load_checkpoint(path)
    assert ck2["marker_names"] == NAMES and ck2["joint_parents"] == solver_synth.PARENTS
    assert ck2["config"] == model.config.to_dict() and "version" in ck2 and "normalisation" in ck2
    _, obs, vis, _, _ = _frames()
    a = solve(model, obs, vis)
    b = solve(loaded, obs, vis, batch_size=5)  # batching must not change results
    for x, y in zip(a, b):
        assert x.shape == y.shape and np.allclose(x, y, atol=1e-5)
