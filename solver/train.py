"""Training the solver on the HDF5 schema: statistics, the loop, validation, checkpoints and resume.

Library code (no click): :func:`train` takes a :class:`TrainConfig` and returns a summary dict.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from occlu.core.errors import InputError

from .checkpoint import make_checkpoint, model_from_checkpoint, read_checkpoint, save_checkpoint
from .data import Augment, FrameStream, read_info, sample_frames, split_sequences
from .infer import pick_device
from .model import OpenMoCapSolver, SolverConfig, reference_indices, solver_loss
from .rotations import geodesic_angle, procrustes


@dataclass
class TrainConfig:
    data: str
    out: str
    val: str | None = None
    epochs: int = 20
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.01
    warmup: float = 0.05  # fraction of the steps
    val_fraction: float = 0.1
    val_max_frames: int = 20000
    seed: int = 0
    workers: int = 1
    device: str | None = None  # None: CUDA when available, else CPU
    resume: bool = False
    augment: bool = True
    stats_frames: int = 20000
    w_visible: float = 1.0
    w_rot: float = 1.0
    max_steps: int | None = None  # stop early (tests, benchmarks)
    model: SolverConfig = field(default_factory=SolverConfig)
    augment_config: Augment = field(default_factory=Augment)


def dataset_statistics(path, ranges, ref_idx: list[int], parents, rng: np.random.Generator,
                       max_frames: int = 20000) -> dict:
    """Normalisation scale, the reference shape of the alignment markers (generalised Procrustes mean of the clean
    markers) and median rest offsets of the skeleton, from up to ``max_frames`` training frames."""
    s = sample_frames(path, ranges, max_frames, rng)
    obs = torch.from_numpy(s["observed"])
    vis = torch.from_numpy(s["visible"])
    c = OpenMoCapSolver.robust_centroid(obs, vis)
    clean = torch.from_numpy(s["markers"]).double()
    scale = float(((clean - c[:, None].double()).norm(dim=-1) ** 2).mean().sqrt())
    if not math.isfinite(scale) or scale <= 0:
        scale = 1.0
    pts = clean[:, ref_idx]
    pts = pts - pts.mean(1, keepdim=True)
    mean = pts[0]
    for _ in range(6):
        r, t = procrustes(pts, mean.expand_as(pts))
        aligned = pts @ r.transpose(1, 2) + t[:, None]
        mean = aligned.mean(0)
        mean = mean - mean.mean(0)
    g = s["joint_rotations"].astype(np.float64)
    p = s["joints"].astype(np.float64)
    offsets = np.zeros((p.shape[1], 3))
    for j, par in enumerate(parents):
        if par >= 0:
            offsets[j] = np.median(np.einsum("tji,tj->ti", g[:, par], p[:, j] - p[:, par]), axis=0)
    return {"scale": scale, "reference_shape": mean.float(), "rest_offsets": offsets, "frames": len(clean)}


def _to(batch: dict, device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


@torch.no_grad()
def validate(model: OpenMoCapSolver, loader, device, max_frames: int | None = None) -> dict:
    model.eval()
    jpe = joe = 0.0
    n = 0
    for batch in loader:
        batch = _to(batch, device)
        out = model(batch["observed"], batch["visible"])
        b = len(batch["visible"])
        jpe += float((out["joints"] - batch["joints"]).norm(dim=-1).mean(-1).sum())
        joe += float(geodesic_angle(out["rotations"], batch["joint_rotations"]).mean(-1).sum())
        n += b
        if max_frames and n >= max_frames:
            break
    model.train()
    if n == 0:
        return {}
    return {"frames": n, "jpe_cm": 100.0 * jpe / n, "joe_deg": math.degrees(joe / n)}


def _loader(stream: FrameStream, workers: int, device) -> DataLoader:
    return DataLoader(stream, batch_size=None, num_workers=workers, pin_memory=(device.type == "cuda"),
                      worker_init_fn=_worker_init if workers else None)


def _worker_init(_):
    torch.set_num_threads(1)


def _schedule(total: int, warmup: float):
    w = max(1, int(total * warmup))

    def f(step):
        if step < w:
            return (step + 1) / w
        prog = min(1.0, (step - w) / max(1, total - w))
        return 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * prog))

    return f


def train(cfg: TrainConfig, progress: bool = True) -> dict:
    """Train (or resume) and write the checkpoint to ``cfg.out`` after every epoch. Returns a summary."""
    device = pick_device(cfg.device)
    torch.manual_seed(cfg.seed)
    info = read_info(cfg.data)
    if cfg.val:
        vinfo = read_info(cfg.val)
        if vinfo.marker_names != info.marker_names or vinfo.joint_names != info.joint_names:
            raise InputError(cfg.val, "marker_names", "validation file has other markers or joints than the data")
        train_ids, val_ids = list(range(info.n_sequences)), list(range(vinfo.n_sequences))
    else:
        vinfo = info
        train_ids, val_ids = split_sequences(info, cfg.val_fraction, cfg.seed)
    train_ranges = info.ranges(train_ids)
    val_ranges = vinfo.ranges(val_ids)
    n_train = sum(b - a for a, b in train_ranges)
    if n_train == 0:
        raise InputError(cfg.data, "sequences", "no training frames")

    resume_ck = None
    if cfg.resume and os.path.exists(cfg.out):
        resume_ck = read_checkpoint(cfg.out)
        if resume_ck.get("marker_names") != info.marker_names or resume_ck.get("joint_names") != info.joint_names:
            raise InputError(cfg.out, "marker_names", "checkpoint was trained on other markers or joints")
    if resume_ck is not None:
        model = model_from_checkpoint(resume_ck)
        mcfg = model.config
        ref_names = resume_ck["reference_markers"]
        rest_offsets = resume_ck["rest_offsets"]
        stats = resume_ck["training"].get("statistics", {})
    else:
        mcfg = cfg.model
        ref_idx = reference_indices(info.marker_names)
        ref_names = [info.marker_names[i] for i in ref_idx]
        st = dataset_statistics(cfg.data, train_ranges, ref_idx, info.joint_parents,
                                np.random.default_rng([cfg.seed, 1]), cfg.stats_frames)
        model = OpenMoCapSolver(mcfg, len(info.marker_names), len(info.joint_names), ref_idx,
                                st["reference_shape"], st["scale"])
        rest_offsets = st["rest_offsets"]
        stats = {"scale_m": st["scale"], "frames_sampled": st["frames"]}
    model.to(device).train()

    aug = cfg.augment_config if cfg.augment else None
    stream = FrameStream(cfg.data, train_ranges, cfg.batch_size, shuffle=True, seed=cfg.seed, augment=aug,
                         drop_last=n_train >= cfg.batch_size)
    vstream = FrameStream(vinfo.path, val_ranges, max(cfg.batch_size, 512), shuffle=False) if val_ranges else None
    steps_per_epoch = max(1, len(stream))
    total = cfg.epochs * steps_per_epoch
    if cfg.max_steps:
        total = min(total, cfg.max_steps)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _schedule(total, cfg.warmup))
    start_epoch, step = 0, 0
    history: list[dict] = []
    if resume_ck is not None and "optimizer" in resume_ck:
        opt.load_state_dict(resume_ck["optimizer"])
        sched.load_state_dict(resume_ck["scheduler"])
        start_epoch = int(resume_ck["epoch"]) + 1
        step = int(resume_ck["step"])
        history = list(resume_ck["training"].get("history", []))

    data_summary = {
        "file": os.path.abspath(cfg.data), "frames": info.n_frames, "sequences": info.n_sequences,
        "train_frames": n_train, "train_sequences": len(train_ids),
        "val_file": os.path.abspath(vinfo.path) if val_ranges else None,
        "val_frames": sum(b - a for a, b in val_ranges), "val_sequences": [str(vinfo.sequences["name"][i])
                                                                          for i in val_ids],
        "generator_version": info.generator_version,
    }
    train_cfg = {k: v for k, v in asdict(cfg).items() if k not in ("model", "augment_config")}
    train_cfg["augment_config"] = asdict(cfg.augment_config)

    val_metrics: dict = {}
    t0 = time.perf_counter()
    bar = tqdm(total=total, initial=min(step, total), disable=not progress, desc="train", unit="step",
               dynamic_ncols=True)
    epoch = start_epoch - 1
    for epoch in range(start_epoch, cfg.epochs):
        if step >= total:
            break
        stream.set_epoch(epoch)
        run_loss, nb = 0.0, 0
        for batch in _loader(stream, cfg.workers, device):
            batch = _to(batch, device)
            out = model(batch["observed"], batch["visible"])
            losses = solver_loss(out, batch, model.scale, w_visible=cfg.w_visible, w_rot=cfg.w_rot)
            opt.zero_grad(set_to_none=True)
            losses["total"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            step += 1
            nb += 1
            run_loss += float(losses["total"].detach())
            post = {"loss": f"{run_loss / nb:.4f}"}
            if val_metrics:
                post.update(jpe=f"{val_metrics['jpe_cm']:.2f}cm", joe=f"{val_metrics['joe_deg']:.1f}deg")
            bar.set_postfix(post, refresh=False)
            bar.update(1)
            if step >= total:
                break
        if vstream is not None:
            val_metrics = validate(model, _loader(vstream, cfg.workers, device), device, cfg.val_max_frames)
        history.append({"epoch": epoch, "step": step, "loss": run_loss / max(nb, 1), **val_metrics})
        if val_metrics:
            bar.set_postfix(loss=f"{run_loss / max(nb, 1):.4f}", jpe=f"{val_metrics['jpe_cm']:.2f}cm",
                            joe=f"{val_metrics['joe_deg']:.1f}deg")
        training = {"data": data_summary, "statistics": stats, "epochs": epoch + 1, "steps": step,
                    "history": history, "validation": val_metrics, "train_config": train_cfg}
        ck = make_checkpoint(model, marker_names=info.marker_names, joint_names=info.joint_names,
                             joint_parents=info.joint_parents, reference_markers=ref_names,
                             rest_offsets=rest_offsets, training=training,
                             optimizer=opt.state_dict(), scheduler=sched.state_dict(), epoch=epoch, step=step)
        save_checkpoint(cfg.out, ck)
    bar.close()
    return {"out": cfg.out, "epochs": epoch + 1, "steps": step, "seconds": time.perf_counter() - t0,
            "history": history, "validation": val_metrics, "device": str(device)}
