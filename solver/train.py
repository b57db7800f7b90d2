"""Training the solver on the HDF5 schema: statistics, the loop, validation, checkpoints and resume.

Library code (no click): :func:`train` takes a :class:`TrainConfig` and returns a summary dict.

Started by ``torchrun`` (``RANK``/``WORLD_SIZE``/``LOCAL_RANK`` in the environment, :mod:`solver.distributed`) it
trains data-parallel: every rank computes the same statistics and initial weights from the whole training split,
streams only its own share of the sequences, and DistributedDataParallel averages the gradients. The loss means are
normalised by the counts of the *global* batch (:func:`solver.model.solver_loss`'s ``denominators``, one small
all-reduce a step that also tells every rank when any of them has run out of data), so N ranks × batch B take the
same steps as one process with batch N·B on the same frames. Rank 0 writes the checkpoint (``training.world_size``
records N); ``--resume`` reloads it on every rank.

Beside the checkpoint rank 0 writes the metrics CSV (per epoch, and every ``log_every`` steps), the PNG of its
curves at the end and TensorBoard events when ``tensorboard`` is installed (:mod:`solver.metrics`); ``--resume``
appends to them. ``init`` fine-tunes: the weights, normalisation and reference shape of another checkpoint, a fresh
optimiser and schedule. ``subject_augment`` (:mod:`solver.augment`) varies marker placement, marker set and body
proportions per sequence.
"""
from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader
from tqdm import tqdm

from occlu.core.errors import InputError

from .checkpoint import make_checkpoint, model_from_checkpoint, read_checkpoint, save_checkpoint
from .augment import Mirror, SubjectAugment, assign_markers
from .data import Augment, FrameStream, read_info, sample_frames, split_sequences
from .distributed import Dist, from_env, shard_sequences
from .infer import pick_device
from .metrics import LOSS_TERMS, MetricsLog, plot_metrics
from .model import (OpenMoCapSolver, SolverConfig, loss_counts, model_inputs, reference_indices, solver_loss,
                    with_offsets)
from .rotations import geodesic_angle, procrustes
from .threads import torch_threads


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
    shuffle: bool = True  # False: frames in file order, no shuffling (deterministic checks)
    stats_frames: int = 20000
    w_visible: float = 1.0
    w_rot: float = 1.0
    max_steps: int | None = None  # stop early (tests, benchmarks)
    init: str | None = None  # fine-tune from this checkpoint's weights (fresh optimiser); ignored when resuming
    log_every: int = 0  # also a metrics row every N optimiser steps (0: per epoch only)
    metrics: bool = True  # the metrics CSV / PNG / TensorBoard beside the checkpoint
    model: SolverConfig = field(default_factory=SolverConfig)
    augment_config: Augment = field(default_factory=Augment)
    subject_augment: SubjectAugment | None = None
    #: left-right mirroring: the share of frames mirrored (solver.augment.Mirror; 0 = none, as before)
    mirror: float = 0.0
    #: on a CPU, each batch as this many micro-batches side by side, one thread each with one torch thread (None:
    #: torch's thread count; 1: one pass with every torch thread). One process only: under torchrun each rank
    #: runs its batch in one pass
    micro_batches: int | None = None
    #: the transformer blocks' number format while training (solver.infer.PRECISIONS: "bf16" autocasts them to
    #: bfloat16, the weights, optimiser and losses stay fp32; "auto": bf16 where the CPU has native bf16 units or
    #: on a bf16-capable GPU). The checkpoint's weights are fp32 either way
    precision: str = "fp32"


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
def validate(model: OpenMoCapSolver, loader, device, max_frames: int | None = None,
             dist: Dist | None = None, constrained: list[int] | None = None) -> dict:
    """Mean joint position / orientation errors over ``loader`` (up to ``max_frames``); with several ranks each
    validates its own share (``loader`` None for a rank without one) and the sums are reduced over the ranks.
    ``constrained``: joint indices of ``joe_constrained_deg`` (the joints the markers determine)."""
    model.eval()
    jpe = joe = joe_c = 0.0
    n = 0
    for batch in (loader if loader is not None else ()):
        batch = _to(batch, device)
        out = model(*model_inputs(batch))
        b = len(batch["visible"])
        jpe += float((out["joints"] - batch["joints"]).norm(dim=-1).mean(-1).sum())
        ang = geodesic_angle(out["rotations"], batch["joint_rotations"])
        joe += float(ang.mean(-1).sum())
        if constrained:
            joe_c += float(ang[:, constrained].mean(-1).sum())
        n += b
        if max_frames and n >= max_frames:
            break
    model.train()
    if dist is not None and dist.enabled:
        jpe, joe, joe_c, n = dist.all_sum([jpe, joe, joe_c, n], device)
    if n == 0:
        return {}
    res = {"frames": n, "jpe_cm": 100.0 * jpe / n, "joe_deg": math.degrees(joe / n)}
    if constrained:
        res["joe_constrained_deg"] = math.degrees(joe_c / n)
    return res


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


def micro_batch_count(cfg: TrainConfig, device: torch.device, dist: Dist) -> int:
    """How many micro-batches side by side a training step runs (:attr:`TrainConfig.micro_batches`)."""
    if device.type != "cpu" or dist.enabled:
        return 1
    n = torch.get_num_threads() if cfg.micro_batches is None else int(cfg.micro_batches)
    if n < 1:
        raise ValueError(f"micro_batches must be at least 1, got {cfg.micro_batches}")
    return min(n, cfg.batch_size)


def side_by_side_backward(model: nn.Module, batch: dict, pool: ThreadPoolExecutor, parts: int, scale, cfg: TrainConfig
                          ) -> dict[str, torch.Tensor]:
    """Forward and backward of one batch as ``parts`` micro-batches, each in a thread of ``pool`` with one torch
    thread (torch's count restored afterwards): the network's operators are too small for torch to spread one over
    two cores well, and whole micro-batches side by side do (docs/solver.md, "Training speed"). Each part's loss
    means are divided by the whole batch's counts (:func:`~solver.model.loss_counts`), so the parts' losses sum to
    the batch's loss and their gradients, summed into the parameters' ``.grad``, to its gradient (equal up to float
    rounding; the same from run to run: the sum of two gradients does not depend on which thread adds first).
    Returns the batch's loss terms (detached)."""
    counts = loss_counts(batch)
    n = len(batch["visible"])
    edges = np.linspace(0, n, parts + 1).round().astype(np.int64)
    pieces = [{k: v[a:b] for k, v in batch.items()} for a, b in zip(edges[:-1], edges[1:]) if b > a]

    def run(piece):
        with torch.enable_grad():  # grad mode is per thread
            out = model(*model_inputs(piece))
            losses = solver_loss(out, piece, scale, w_visible=cfg.w_visible, w_rot=cfg.w_rot, denominators=counts)
            losses["total"].backward()
        return {k: v.detach() for k, v in losses.items()}

    with torch_threads(1):
        parts_losses = list(pool.map(run, pieces))
    return {k: sum((p[k] for p in parts_losses[1:]), parts_losses[0][k]) for k in parts_losses[0]}


def with_context(model: OpenMoCapSolver, context, src) -> OpenMoCapSolver:
    """``model`` with temporal context ``context`` (seconds): a per-frame model gets the context layer at zero
    (so it starts as the model it was); a model with other offsets is refused."""
    want = SolverConfig(context=tuple(context)).context
    if model.config.context == want:
        return model
    if model.config.context:
        raise InputError(src, "config.context", f"the checkpoint reads context at {list(model.config.context)} s, "
                                                f"not {list(want)} s")
    return with_offsets(model, want)


def _context_steps(mcfg: SolverConfig, info, vinfo) -> tuple[int, ...] | None:
    """Frame steps of the model's context offsets at the data's frame rate (one rate for training and
    validation data); None for a per-frame model."""
    if not mcfg.context:
        return None
    from .context import frame_offsets

    rates = {float(r) for d in (info, vinfo) for r in np.asarray(d.sequences.get("fps", []), dtype=float)}
    if len(rates) != 1:
        raise InputError(info.path, "fps", f"temporal context needs one frame rate in the data, found "
                                           f"{sorted(rates) or 'none'}")
    try:
        return frame_offsets(mcfg.context, rates.pop())
    except ValueError as err:
        raise InputError(info.path, "fps", str(err)) from None


def train(cfg: TrainConfig, progress: bool = True, dist: Dist | None = None) -> dict:
    """Train (or resume) and write the checkpoint to ``cfg.out`` after every epoch. Returns a summary.

    ``dist``: the data-parallel rank (default: from torchrun's environment variables, one process without them);
    the process group is opened here and closed on return. Only rank 0 shows progress and writes the checkpoint."""
    dist = from_env() if dist is None else dist
    device = dist.device(pick_device(cfg.device))
    dist.start(device)
    try:
        return _train(cfg, progress and dist.is_main, dist, device)
    finally:
        dist.stop()


def _train(cfg: TrainConfig, progress: bool, dist: Dist, device: torch.device) -> dict:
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
    # each rank streams its own share of whole sequences; statistics and the schedule use the whole split
    shares = shard_sequences(train_ids, info.sequences["length"], dist.world_size)
    share_frames = [sum(b - a for a, b in info.ranges(ids)) for ids in shares]
    my_ranges = info.ranges(shares[dist.rank])
    my_val_ranges = vinfo.ranges(val_ids[dist.rank::dist.world_size])

    resume_ck = None
    if cfg.resume and os.path.exists(cfg.out):
        resume_ck = read_checkpoint(cfg.out)
    elif cfg.init:
        resume_ck = read_checkpoint(cfg.init)  # weights only: a fresh optimiser and schedule
        resume_ck = {k: v for k, v in resume_ck.items() if k not in ("optimizer", "scheduler")}
    if resume_ck is not None:
        src = cfg.out if cfg.resume and os.path.exists(cfg.out) else cfg.init
        if resume_ck.get("marker_names") != info.marker_names or resume_ck.get("joint_names") != info.joint_names:
            raise InputError(src, "marker_names", "checkpoint was trained on other markers or joints")
        model = model_from_checkpoint(resume_ck)
        if cfg.model.context and not (cfg.resume and os.path.exists(cfg.out)):
            model = with_context(model, cfg.model.context, src)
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
    steps = _context_steps(mcfg, info, vinfo)
    from .infer import resolve_precision, set_block_precision

    precision = resolve_precision(cfg.precision, device)
    set_block_precision(model, precision)
    net = model
    if dist.enabled:  # gradients averaged over the ranks; the buffers (scale, reference shape) are constants
        import inspect

        from torch.nn.parallel import DistributedDataParallel

        no_sync = ({"forward_sync_buffers": False}  # torch >= 2.13 name; broadcast_buffers before it
                   if "forward_sync_buffers" in inspect.signature(DistributedDataParallel).parameters
                   else {"broadcast_buffers": False})
        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None, **no_sync)

    aug = cfg.augment_config if cfg.augment else None
    rank_key = dist.rank if dist.enabled else None
    subject = cfg.subject_augment if cfg.augment else None
    marker_joint = mirror = smp = None
    if subject is not None or (cfg.augment and cfg.mirror > 0):
        smp = sample_frames(cfg.data, train_ranges, 2000, np.random.default_rng([cfg.seed, 2]))
    if subject is not None:  # the joint each marker rides on, from the clean markers of sample frames
        marker_joint = assign_markers(smp["markers"], smp["joints"], smp["joint_rotations"])
    if cfg.augment and cfg.mirror > 0:  # the counterparts and the rest pose's mirror plane, from the same frames
        mirror = Mirror.from_frames(cfg.mirror, info.marker_names, info.joint_names, info.joint_parents, smp)
    stream = FrameStream(cfg.data, my_ranges, cfg.batch_size, shuffle=cfg.shuffle, seed=cfg.seed, augment=aug,
                         drop_last=min(share_frames) >= cfg.batch_size, rank=rank_key, subject=subject,
                         marker_joint=marker_joint, parents=info.joint_parents, mirror=mirror, context=steps)
    vstream = (FrameStream(vinfo.path, my_val_ranges, max(cfg.batch_size, 512), shuffle=False, context=steps)
               if my_val_ranges else None)
    # every rank takes the same number of steps: as many as the smallest share gives
    steps_per_epoch = max(1, min(len(FrameStream(cfg.data, info.ranges(ids), cfg.batch_size,
                                                 drop_last=stream.drop_last)) for ids in shares))
    total = cfg.epochs * steps_per_epoch
    if cfg.max_steps:
        total = min(total, cfg.max_steps)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _schedule(total, cfg.warmup))
    start_epoch, step = 0, 0
    history: list[dict] = []
    resumed = resume_ck is not None and "optimizer" in resume_ck
    if resumed:
        opt.load_state_dict(resume_ck["optimizer"])
        sched.load_state_dict(resume_ck["scheduler"])
        start_epoch = int(resume_ck["epoch"]) + 1
        step = int(resume_ck["step"])
        history = list(resume_ck["training"].get("history", []))
    from .evaluate import constrained_joints

    cnames = set(constrained_joints(info.joint_names, info.marker_names))
    constrained = [i for i, n in enumerate(info.joint_names) if n in cnames]
    mlog = MetricsLog(cfg.out, enabled=dist.is_main and cfg.metrics, resume_step=step if resumed else None)

    data_summary = {
        "file": os.path.abspath(cfg.data), "frames": info.n_frames, "sequences": info.n_sequences,
        "train_frames": n_train, "train_sequences": len(train_ids),
        "val_file": os.path.abspath(vinfo.path) if val_ranges else None,
        "val_frames": sum(b - a for a, b in val_ranges), "val_sequences": [str(vinfo.sequences["name"][i])
                                                                          for i in val_ids],
        "generator_version": info.generator_version,
        "frames_per_rank": share_frames,
    }
    train_cfg = {k: v for k, v in asdict(cfg).items() if k not in ("model", "augment_config")}
    train_cfg["augment_config"] = asdict(cfg.augment_config)
    train_cfg["subject_augment"] = asdict(cfg.subject_augment) if cfg.subject_augment is not None else None

    val_metrics: dict = {}
    t0 = time.perf_counter()
    t_offset = mlog.time_offset if mlog.enabled else 0.0
    since = {"t": t0, "frames": 0.0, "steps": 0, "terms": dict.fromkeys(LOSS_TERMS, 0.0)}

    def _terms_row(terms, n):
        return {f"loss_{k}": terms[k] / max(n, 1) for k in LOSS_TERMS}

    parts = micro_batch_count(cfg, device, dist)
    train_cfg["micro_batches_used"] = parts
    train_cfg["precision_used"] = precision
    # (shut down after the loop; on an error its idle threads end when it is collected)
    pool = ThreadPoolExecutor(parts, thread_name_prefix="train") if parts > 1 else None
    bar = tqdm(total=total, initial=min(step, total), disable=not progress, desc="train", unit="step",
               dynamic_ncols=True)
    epoch = start_epoch - 1
    done = start_epoch  # epochs finished (the loop's index runs one past the last when max_steps ends it)
    for epoch in range(start_epoch, cfg.epochs):
        if step >= total:
            break
        stream.set_epoch(epoch)
        run_loss, nb = 0.0, 0
        ep_terms = dict.fromkeys(LOSS_TERMS, 0.0)
        ep_t, ep_frames = time.perf_counter(), 0.0
        batches = iter(_loader(stream, cfg.workers, device))
        while True:
            batch = next(batches, None)
            denominators = None
            if dist.enabled:  # does every rank have a batch? and the global batch's loss denominators
                have, *counts = dist.all_sum([batch is not None, *(loss_counts(batch) if batch is not None
                                                                   else [0.0] * 4)], device)
                if have < dist.world_size:
                    break
                denominators = [c / dist.world_size for c in counts]
            elif batch is None:
                break
            batch = _to(batch, device)
            opt.zero_grad(set_to_none=True)
            if pool is not None:
                losses = side_by_side_backward(model, batch, pool, parts, model.scale, cfg)
            else:
                out = net(*model_inputs(batch))
                losses = solver_loss(out, batch, model.scale, w_visible=cfg.w_visible, w_rot=cfg.w_rot,
                                     denominators=denominators)
                losses["total"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            step += 1
            nb += 1
            run_loss += float(losses["total"].detach())
            bsz = len(batch["visible"]) * dist.world_size
            ep_frames += len(batch["visible"])
            since["frames"] += bsz
            since["steps"] += 1
            for k in LOSS_TERMS:
                v = float(losses[k].detach())
                ep_terms[k] += v
                since["terms"][k] += v
            if cfg.log_every and step % cfg.log_every == 0:
                now = time.perf_counter()
                mlog.log({"kind": "step", "epoch": epoch, "step": step, "time_s": t_offset + now - t0,
                          "lr": sched.get_last_lr()[0], "frames_per_s": since["frames"] / max(now - since["t"], 1e-9),
                          **_terms_row(since["terms"], since["steps"])})
                since = {"t": now, "frames": 0.0, "steps": 0, "terms": dict.fromkeys(LOSS_TERMS, 0.0)}
            post = {"loss": f"{run_loss / nb:.4f}"}
            if val_metrics:
                post.update(jpe=f"{val_metrics['jpe_cm']:.2f}cm", joe=f"{val_metrics['joe_deg']:.1f}deg")
            bar.set_postfix(post, refresh=False)
            bar.update(1)
            if step >= total:
                break
        ep_seconds = time.perf_counter() - ep_t
        if dist.enabled:  # the global batch's loss is the mean of the ranks' parts
            run_loss, nb, ep_frames, *tv = dist.all_sum([run_loss, nb, ep_frames,
                                                         *(ep_terms[k] for k in LOSS_TERMS)], device)
            nb = int(nb)
            ep_terms = dict(zip(LOSS_TERMS, tv))  # / nb (now steps x ranks): the mean of the ranks' parts
        if val_ranges:
            vcap = math.ceil(cfg.val_max_frames / dist.world_size) if cfg.val_max_frames else None
            val_metrics = validate(model, _loader(vstream, cfg.workers, device) if vstream else None, device,
                                   vcap, dist, constrained)
        history.append({"epoch": epoch, "step": step, "loss": run_loss / max(nb, 1), **val_metrics})
        done = epoch + 1
        if val_metrics:
            bar.set_postfix(loss=f"{run_loss / max(nb, 1):.4f}", jpe=f"{val_metrics['jpe_cm']:.2f}cm",
                            joe=f"{val_metrics['joe_deg']:.1f}deg")
        if not dist.is_main:
            continue
        training = {"data": data_summary, "statistics": stats, "epochs": epoch + 1, "steps": step,
                    "history": history, "validation": val_metrics, "train_config": train_cfg,
                    "world_size": dist.world_size}
        ck = make_checkpoint(model, marker_names=info.marker_names, joint_names=info.joint_names,
                             joint_parents=info.joint_parents, reference_markers=ref_names,
                             rest_offsets=rest_offsets, training=training,
                             optimizer=opt.state_dict(), scheduler=sched.state_dict(), epoch=epoch, step=step)
        save_checkpoint(cfg.out, ck)
        mlog.log({"kind": "epoch", "epoch": epoch, "step": step, "time_s": t_offset + time.perf_counter() - t0,
                  "lr": sched.get_last_lr()[0], "frames_per_s": ep_frames / max(ep_seconds, 1e-9),
                  **_terms_row(ep_terms, nb), "val_jpe_cm": val_metrics.get("jpe_cm"),
                  "val_joe_deg": val_metrics.get("joe_deg"),
                  "val_joe_constrained_deg": val_metrics.get("joe_constrained_deg")})
    bar.close()
    if pool is not None:
        pool.shutdown()
    if mlog.enabled:
        mlog.close()
        plot_metrics(mlog.paths["csv"], mlog.paths["png"])
    dist.barrier()  # every rank returns after the last checkpoint is in place
    return {"out": cfg.out, "epochs": done, "steps": step, "seconds": time.perf_counter() - t0,
            "history": history, "validation": val_metrics, "device": str(device), "rank": dist.rank,
            "world_size": dist.world_size}
