"""The OpenMoCap solver, CPU-sized (docs/solver.md).

Per frame; optionally with the observed markers of a few neighbouring frames (``context``, below):

1. **Position solver.** Visible markers are centred by a robust centroid (per-axis median of the visible markers),
   divided by the data scale and embedded per marker (linear + a learned marker-identity embedding). An occluded
   marker is one shared learnable token (+ its identity embedding) — its input value never enters the network.
   J learned joint query tokens join the M marker tokens and a stack of pre-norm self-attention blocks runs over
   all M+J tokens together: the *marker–joint chain* (joints relay information between distant markers). Heads give
   every marker (visible ones as a residual correction, so shifted markers get pulled back; occluded ones completed)
   and every joint position.
2. **Alignment.** Rigid Procrustes (SVD) of the *predicted* waist reference markers (by name: STRN, L4, RMWT, LMWT,
   RBWT, RFWT, LBWT, LFWT — those the layout has, at least 3; else all markers) onto a reference shape. Because it
   uses the predicted markers it works when every reference marker was occluded in the input.
3. **Rotation solver.** A second attention stack over the aligned predicted markers and joints; each joint token
   gives a 6D rotation (Zhou et al.) in the aligned frame, turned back to the world frame by the alignment.

Temporal context (not in the paper; ``SolverConfig.context``, offsets in seconds, :mod:`solver.context`): each
marker token also gets, for every offset, where that marker was seen in the neighbouring frame (relative to this
frame's centroid, in units of the data scale) and whether it was seen: 4 numbers per offset through one linear
layer, added to the marker's embedding (visible or occluded). That layer starts at zero, so a model fine-tuned with
context from one trained without starts as that model.

Ablations (paper Table 2): ``chain=False`` — an attention mask lets joints see only visible markers (and joints),
and occluded markers are read out afterwards (they see visible markers and joints, nobody sees them);
``decouple=False`` — one network: inputs are aligned in preprocessing from the *raw* visible reference markers
(identity where fewer than 3 are visible), and the same stack outputs markers, joints and rotations.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from occlu.core.marker_names import REFERENCE_MARKERS
from solver.rotations import procrustes, sixd_to_matrix


@dataclass
class SolverConfig:
    d_model: int = 64
    heads: int = 2
    ff_mult: int = 2
    pos_layers: int = 4
    rot_layers: int = 2
    dropout: float = 0.0
    chain: bool = True
    decouple: bool = True
    #: temporal context: offsets in seconds of the neighbouring frames the position solver reads (empty: per frame)
    context: tuple = ()

    def __post_init__(self):
        from .context import check_offsets

        self.context = check_offsets(self.context) if self.context else ()

    def to_dict(self) -> dict:
        d = asdict(self)
        d["context"] = list(self.context)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "SolverConfig":
        known = set(cls.__dataclass_fields__)
        return cls(**{k: (tuple(v) if k == "context" else v) for k, v in d.items() if k in known})


def _bare(name: str) -> str:
    return name.split(":")[-1].strip().upper()


def reference_indices(marker_names: list[str], wanted=REFERENCE_MARKERS) -> list[int]:
    """Indices of the waist reference markers present (by name, ignoring ``Subject:`` prefixes and case); when
    fewer than 3 are present, every marker (the documented default)."""
    bare = [_bare(n) for n in marker_names]
    idx = [bare.index(w) for w in wanted if w in bare]
    return idx if len(idx) >= 3 else list(range(len(marker_names)))


class Block(nn.Module):
    """Pre-norm transformer block (self-attention + GELU MLP) on (B, L, D) with an optional bool mask
    (B, 1, L, L), True = may attend."""

    def __init__(self, d: int, heads: int, ff: int, dropout: float = 0.0):
        super().__init__()
        if d % heads:
            raise ValueError("d_model must be divisible by heads")
        self.heads = heads
        self.dropout = dropout
        self.norm1 = nn.LayerNorm(d)
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)
        self.norm2 = nn.LayerNorm(d)
        self.fc1 = nn.Linear(d, ff)
        self.fc2 = nn.Linear(ff, d)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        b, n, d = x.shape
        # unbind first, then transpose each: measurably faster on CPU than one 5-D permute (same numbers)
        q, k, v = self.qkv(self.norm1(x)).view(b, n, 3, self.heads, d // self.heads).unbind(2)
        p = self.dropout if self.training else 0.0
        a = F.scaled_dot_product_attention(q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2), attn_mask=mask,
                                           dropout_p=p)
        x = x + self.proj(a.transpose(1, 2).reshape(b, n, d))
        return x + self.fc2(F.gelu(self.fc1(self.norm2(x))))


class Stack(nn.Module):
    """Transformer blocks and a final layer norm. ``compute_dtype`` (not saved; default None = the weights'
    dtype): run the blocks under :func:`torch.autocast` in this dtype (``torch.bfloat16``), returning float32;
    set by :func:`solver.infer.solve` for ``precision="bf16"``."""

    def __init__(self, layers: int, d: int, heads: int, ff: int, dropout: float = 0.0):
        super().__init__()
        self.blocks = nn.ModuleList(Block(d, heads, ff, dropout) for _ in range(layers))
        self.norm = nn.LayerNorm(d)
        self.compute_dtype: torch.dtype | None = None

    def forward(self, x, mask=None):
        if self.compute_dtype is not None:
            with torch.autocast(x.device.type, dtype=self.compute_dtype):
                y = self._run(x, mask)
            return y.float()
        return self._run(x, mask)

    def _run(self, x, mask):
        for blk in self.blocks:
            x = blk(x, mask)
        return self.norm(x)


class OpenMoCapSolver(nn.Module):
    """Inputs in metres, world frame: ``observed`` (B, M, 3) (any value, NaN allowed, where not visible),
    ``visible`` (B, M) bool. Returns a dict with world-frame ``markers`` (B,M,3), ``joints`` (B,J,3),
    ``rotations`` (B,J,3,3) global joint rotations, plus ``centroid`` (B,3) and ``align`` (B,3,3)."""

    def __init__(self, config: SolverConfig, n_markers: int, n_joints: int, ref_idx: list[int],
                 ref_shape: torch.Tensor, scale: float):
        super().__init__()
        self.config = config
        self.n_markers, self.n_joints = n_markers, n_joints
        d, ff = config.d_model, config.d_model * config.ff_mult
        self.register_buffer("ref_idx", torch.as_tensor(ref_idx, dtype=torch.long))
        ref_shape = torch.as_tensor(ref_shape, dtype=torch.float32)
        self.register_buffer("ref_shape", (ref_shape - ref_shape.mean(0)) / scale)  # normalised, centred
        self.register_buffer("scale", torch.tensor(float(scale)))
        # position solver
        self.marker_in = nn.Linear(3, d)
        self.marker_id = nn.Parameter(torch.randn(n_markers, d) * 0.02)
        self.occluded_token = nn.Parameter(torch.randn(d) * 0.02)
        self.joint_query = nn.Parameter(torch.randn(n_joints, d) * 0.02)
        layers = config.pos_layers + (0 if config.decouple else config.rot_layers)
        self.pos_net = Stack(layers, d, config.heads, ff, config.dropout)
        self.marker_out = nn.Linear(d, 3)
        self.joint_out = nn.Linear(d, 3)
        if config.context:  # 4 numbers per offset: the neighbour's position and its "seen" flag; starts at zero
            self.context_in = nn.Linear(4 * len(config.context), d)
            with torch.no_grad():
                self.context_in.weight.zero_()
                self.context_in.bias.zero_()
        # rotation solver
        if config.decouple:
            self.rot_marker_in = nn.Linear(3, d)
            self.rot_joint_in = nn.Linear(3, d)
            self.rot_id = nn.Parameter(torch.randn(n_markers + n_joints, d) * 0.02)
            self.rot_net = Stack(config.rot_layers, d, config.heads, ff, config.dropout)
        self.rot_out = nn.Linear(d, 6)
        with torch.no_grad():  # start near the identity rotation
            self.rot_out.weight.mul_(0.1)
            self.rot_out.bias.copy_(torch.tensor([1.0, 0, 0, 0, 1.0, 0]))

    # -- pieces -----------------------------------------------------------------------------------------------
    @staticmethod
    def robust_centroid(observed: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
        """Per-axis median of the visible markers (B, 3); 0 for a frame with none visible."""
        x = torch.where(visible[..., None], observed, torch.full_like(observed, float("nan")))
        c = torch.nanmedian(x, dim=1).values
        return torch.nan_to_num(c, nan=0.0)

    def _no_chain_mask(self, visible: torch.Tensor) -> torch.Tensor:
        b, m = visible.shape
        j = self.n_joints
        dev = visible.device
        key_vis = torch.cat((visible, torch.zeros(b, j, dtype=torch.bool, device=dev)), 1)  # visible markers
        key_joint = torch.cat((torch.zeros(b, m, dtype=torch.bool, device=dev),
                               torch.ones(b, j, dtype=torch.bool, device=dev)), 1)
        q_sees_joints = torch.cat((~visible, torch.ones(b, j, dtype=torch.bool, device=dev)), 1)  # occluded + joints
        mask = key_vis[:, None, :] | (q_sees_joints[:, :, None] & key_joint[:, None, :])
        mask = mask | torch.eye(m + j, dtype=torch.bool, device=dev)[None]
        return mask[:, None]

    def context_features(self, context_observed: torch.Tensor | None, context_visible: torch.Tensor | None,
                         centroid: torch.Tensor, b: int, align: tuple | None = None) -> torch.Tensor:
        """(B, M, 4K) per marker and offset: the neighbour's position relative to ``centroid``, over the scale (and
        moved by ``align`` = (R, t) as the frame's own markers are, for ``decouple=False``), and its seen flag; zeros
        where not seen (and everywhere when no context is given)."""
        k, m = len(self.config.context), self.n_markers
        if context_observed is None:
            return torch.zeros(b, m, 4 * k, dtype=centroid.dtype, device=centroid.device)
        co = context_observed.to(centroid.dtype)
        if co.shape != (b, k, m, 3):
            raise ValueError(f"context_observed must be ({b}, {k}, {m}, 3), got {tuple(co.shape)}")
        cv = torch.isfinite(co).all(-1)
        if context_visible is not None:
            cv = cv & context_visible.bool()
        rel = (co - centroid[:, None, None]) / self.scale
        if align is not None:
            rel = rel @ align[0].transpose(1, 2)[:, None] + align[1][:, None, None]
        rel = torch.where(cv[..., None], rel, torch.zeros_like(co))
        f = torch.cat((rel, cv[..., None].to(co.dtype)), -1)  # (B, K, M, 4)
        return f.permute(0, 2, 1, 3).reshape(b, m, 4 * k)

    def forward(self, observed: torch.Tensor, visible: torch.Tensor, context_observed: torch.Tensor | None = None,
                context_visible: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """``context_observed`` (B, K, M, 3) / ``context_visible`` (B, K, M): the neighbouring frames' markers for
        a model with ``config.context`` (None: all missing, as at a take's edges); ignored by a model without."""
        cfg = self.config
        observed = observed.to(self.scale.dtype)
        visible = visible.bool() & torch.isfinite(observed).all(-1)
        b, m, _ = observed.shape
        c = self.robust_centroid(observed, visible)
        x = torch.where(visible[..., None], observed - c[:, None], torch.zeros_like(observed)) / self.scale
        ref = self.ref_idx
        eye = torch.eye(3, dtype=x.dtype, device=x.device).expand(b, 3, 3)
        r0, t0 = eye, torch.zeros(b, 3, dtype=x.dtype, device=x.device)
        if not cfg.decouple:  # alignment as preprocessing, from the raw visible reference markers
            r0, t0 = procrustes(x[:, ref], self.ref_shape.expand(b, -1, -1), visible[:, ref].to(x.dtype))
            x = torch.where(visible[..., None], x @ r0.transpose(1, 2) + t0[:, None], x)
        emb = torch.where(visible[..., None], self.marker_in(x), self.occluded_token) + self.marker_id
        if cfg.context:
            emb = emb + self.context_in(self.context_features(context_observed, context_visible, c, b,
                                                              None if cfg.decouple else (r0, t0)))
        tokens = torch.cat((emb, self.joint_query.expand(b, -1, -1)), 1)
        mask = None if cfg.chain else self._no_chain_mask(visible)
        h = self.pos_net(tokens, mask)
        delta = self.marker_out(h[:, :m])
        markers_n = torch.where(visible[..., None], x + delta, delta)
        joints_n = self.joint_out(h[:, m:])
        if cfg.decouple:
            pm = markers_n.detach()
            pj = joints_n.detach()
            ra, ta = procrustes(pm[:, ref], self.ref_shape.expand(b, -1, -1))
            am = pm @ ra.transpose(1, 2) + ta[:, None]
            aj = pj @ ra.transpose(1, 2) + ta[:, None]
            rt = torch.cat((self.rot_marker_in(am), self.rot_joint_in(aj)), 1) + self.rot_id
            hr = self.rot_net(rt)
            rot_aligned = sixd_to_matrix(self.rot_out(hr[:, m:]))
            rotations = ra.transpose(1, 2)[:, None] @ rot_aligned
            align = ra
        else:
            rot_aligned = sixd_to_matrix(self.rot_out(h[:, m:]))
            rotations = r0.transpose(1, 2)[:, None] @ rot_aligned
            # back from the aligned frame: p = R0^T (p' - t0)
            markers_n = (markers_n - t0[:, None]) @ r0
            joints_n = (joints_n - t0[:, None]) @ r0
            align = r0
        return {"markers": markers_n * self.scale + c[:, None], "joints": joints_n * self.scale + c[:, None],
                "rotations": rotations, "centroid": c, "align": align,
                "markers_n": markers_n, "joints_n": joints_n}


def with_offsets(model: "OpenMoCapSolver", context) -> "OpenMoCapSolver":
    """A copy of ``model`` reading temporal context at ``context`` (seconds; empty: per frame) with every other
    weight the same: a new context layer starts at zero (so the copy computes what ``model`` does), a dropped one is
    discarded."""
    from dataclasses import replace

    new = OpenMoCapSolver(replace(model.config, context=tuple(context)), model.n_markers, model.n_joints,
                          model.ref_idx.tolist(), model.ref_shape * model.scale, float(model.scale))
    state = {k: v for k, v in model.state_dict().items() if not k.startswith("context_in.")}
    missing, unexpected = new.load_state_dict(state, strict=False)
    if unexpected or any(not k.startswith("context_in.") for k in missing):
        raise RuntimeError(f"the model's weights do not fit: missing {missing}, unexpected {unexpected}")
    if new.config.context and model.config.context == new.config.context:
        new.context_in.load_state_dict(model.context_in.state_dict())
    return new.train(model.training)


def model_inputs(batch: dict) -> tuple:
    """The positional inputs of :meth:`OpenMoCapSolver.forward` from a batch dict: observed, visible and, when the
    batch has them, the context's observed and visible."""
    from .context import CONTEXT_OBSERVED, CONTEXT_VISIBLE

    if CONTEXT_OBSERVED in batch:
        return batch["observed"], batch["visible"], batch[CONTEXT_OBSERVED], batch[CONTEXT_VISIBLE]
    return batch["observed"], batch["visible"]


def loss_counts(batch: dict[str, torch.Tensor]) -> list[float]:
    """The denominators of :func:`solver_loss`'s means for one batch: occluded, shifted and clean marker-frames,
    and frames. Data-parallel training sums them over the ranks (see ``denominators``)."""
    vis = batch["visible"].bool()
    shifted = batch["shifted"].bool() & vis
    return [float((~vis).sum()), float(shifted.sum()), float((vis & ~shifted).sum()), float(len(vis))]


def solver_loss(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], scale: torch.Tensor,
                w_visible: float = 1.0, w_joint: float = 2.0, w_rot: float = 1.0,
                denominators: list[float] | None = None) -> dict[str, torch.Tensor]:
    """L_P = L_Mocc + L_Mshift + w_visible·L_Mvis + 2·L_J (mean Euclidean distances, in units of the data scale)
    and the per-joint rotation loss L_R = mean Frobenius distance ||R - R_gt|| (no hierarchy weighting).
    ``total = L_P + w_rot·L_R``. L_Mvis (visible, unshifted markers) is our addition: the filled-marker output
    must keep good markers where they are.

    ``denominators`` (data-parallel training): the four :func:`loss_counts` summed over the global batch of all
    ranks, divided by the number of ranks. Each mean is then this rank's sum over that, so the ranks' average
    (what DistributedDataParallel's gradient averaging takes) is the loss of the whole global batch, exactly as
    one process would compute it on the concatenated batches. None: this batch's own counts."""
    vis = batch["visible"].bool()
    shifted = batch["shifted"].bool() & vis
    occ = ~vis
    clean = vis & ~shifted
    em = (out["markers"] - batch["markers"]).norm(dim=-1) / scale
    d_occ, d_shift, d_clean, d_frames = (None,) * 4 if denominators is None else denominators

    def masked(e, m, d):
        m = m.to(e.dtype)
        return (e * m).sum() / (m.sum().clamp_min(1.0) if d is None else (d if d > 0 else 1.0))

    def mean_per_frame(e, d):  # e (B, K): the mean over frames and K
        return e.mean() if d is None else e.mean(-1).sum() / (d if d > 0 else 1.0)

    l_occ, l_shift, l_vis = masked(em, occ, d_occ), masked(em, shifted, d_shift), masked(em, clean, d_clean)
    l_j = mean_per_frame((out["joints"] - batch["joints"]).norm(dim=-1) / scale, d_frames)
    l_r = mean_per_frame((out["rotations"] - batch["joint_rotations"]).flatten(-2).norm(dim=-1), d_frames)
    l_p = l_occ + l_shift + w_visible * l_vis + w_joint * l_j
    return {"total": l_p + w_rot * l_r, "pos": l_p, "occ": l_occ, "shift": l_shift, "vis": l_vis, "joint": l_j,
            "rot": l_r}


def official_size_model(n_markers: int = 56, n_joints: int = 24) -> nn.Module:
    """A random-weight stand-in with the official OpenMoCap sizes (12×768 encoder over markers, 8×512 decoder over
    markers + joints, 12×768 rotation net), for timing only."""

    class Official(nn.Module):
        def __init__(self):
            super().__init__()
            self.m_in = nn.Linear(3, 768)
            self.enc = Stack(12, 768, 12, 3072)
            self.to_dec = nn.Linear(768, 512)
            self.jq = nn.Parameter(torch.zeros(n_joints, 512))
            self.dec = Stack(8, 512, 8, 2048)
            self.pos_out = nn.Linear(512, 3)
            self.r_in = nn.Linear(3, 768)
            self.rot = Stack(12, 768, 12, 3072)
            self.r_out = nn.Linear(768, 6)

        def forward(self, observed, visible):
            x = torch.nan_to_num(observed)
            h = self.enc(self.m_in(x))
            h = self.dec(torch.cat((self.to_dec(h), self.jq.expand(len(x), -1, -1)), 1))
            p = self.pos_out(h)
            r = self.rot(self.r_in(p))
            return sixd_to_matrix(self.r_out(r[:, -n_joints:]))

    return Official()
