"""A body-shape prior for the subject calibration, from the embedded body bank and the packaged marker layouts.

The markers of one take do not say where a bone's frame sits among its markers, nor where a joint centre sits
along a chain whose segments carry one marker each: a constant rotation of a bone's frame is absorbed by its
markers' calibrated offsets, and a joint centre can slide between two single markers. That *gauge* is what a
subject calibration decides and the take does not (benchmarks/capture_gauge.py measures it). A body model decides
it: on a human body, where the hip joint sits relative to the pelvis markers, or the spine joints between ``L4``,
``T10`` and ``C7``, follows from the body's shape, and the shape follows from what the markers do say (distances
between markers, segment lengths).

This module turns the bank's 37 anny bodies into that prior. For every body at rest (rotations relative to the rest
pose are identity there, the convention of the solver's rotations), it records

* each bone's offset from its parent's joint (``head_child - head_parent``, world-aligned at rest), and
* each landmark's offset from the joint of the bone it rides (``marker - head_bone``), for every packaged layout,

and :func:`gaussian` gives the joint Gaussian of any subset of those numbers over the bank: the bank's mean and
covariance (rank at most 36: the bodies differ in a few shape directions), plus the per-subject placement spread of
each landmark (the layout's ``sigma``, tangential to the skin, as ``cmu-occlu generate`` jitters it) and an
isotropic floor. In the calibration's least squares this full-covariance prior replaces the independent pulls of
each offset toward the network's values: the offsets the markers determine are left to the markers, and the ones
they do not are predicted from them through the bank's correlations (a linear regression over body shapes). The
bundle adjustment reweights it per row as a Student-t (:func:`robust_inflation`): a landmark that this subject
carries elsewhere than the bank's bodies do loses its pull instead of dragging the skeleton off the markers. Bones
no marker places (fingers, toes) take the prior's mean given the calibrated rest
(:meth:`ShapeGaussian.conditional_mean`).

``auto`` by default (``mocap-solve solve|eval --shape-prior``, ``KinematicConfig.shape_prior``): only for takes
whose landmarks conform to it, which every generated take does and no shared real capture. On generated takes,
whose markers sit where the packaged layouts put them on bank bodies, it halves the joint error; on the shared real
captures, whose placements differ from the layouts by several centimetres per marker, the skeleton then fits the
measured markers 0.4-1.1 mm worse on average and the kinematic gap fill is worse (docs/mocap_solve.md).

The numbers are read from ``solver/shape_prior.npz``, which ``scripts/export_shape_prior.py`` writes from the bank
with :func:`occlu.analysis.shape_stats.bank_rest_offsets` (the solver does not import the body model; a test checks
the file against a fresh computation).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PRIOR_FILE = Path(__file__).resolve().parents[1] / "shape_prior.npz"


@dataclass(frozen=True)
class ShapeBank:
    """Per bank body (B bodies): ``bone_offsets`` (B, J, 3) over ``joint_names`` (root row zero);
    per layout ``L`` (``layouts``) and landmark: ``marker_offsets[L]`` (B, M_L, 3) from the bone's joint,
    ``marker_normals[L]`` (B, M_L, 3) unit skin normals at rest, ``marker_names[L]``, ``marker_bones[L]`` (bone names),
    ``marker_sigmas[L]`` (M_L,) the layout's placement spread (m)."""

    body_names: tuple[str, ...]
    joint_names: tuple[str, ...]
    parents: np.ndarray
    bone_offsets: np.ndarray
    layouts: tuple[str, ...]
    marker_names: dict
    marker_bones: dict
    marker_offsets: dict
    marker_normals: dict
    marker_sigmas: dict

    @classmethod
    def from_arrays(cls, z) -> "ShapeBank":
        lays = tuple(str(x) for x in z["layouts"])
        return cls(tuple(str(x) for x in z["body_names"]), tuple(str(x) for x in z["joint_names"]),
                   np.asarray(z["parents"]), np.asarray(z["bone_offsets"], np.float64), lays,
                   {k: [str(x) for x in z[f"{k}/names"]] for k in lays},
                   {k: [str(x) for x in z[f"{k}/bones"]] for k in lays},
                   {k: np.asarray(z[f"{k}/offsets"], np.float64) for k in lays},
                   {k: np.asarray(z[f"{k}/normals"], np.float64) for k in lays},
                   {k: np.asarray(z[f"{k}/sigmas"], np.float64) for k in lays})


@functools.lru_cache(maxsize=1)
def shape_bank() -> ShapeBank:
    """The packaged bank statistics (``solver/shape_prior.npz``)."""
    if not PRIOR_FILE.is_file():
        raise FileNotFoundError(2, "the shape prior's statistics are missing (run scripts/export_shape_prior.py or "
                                   "reinstall the package)", str(PRIOR_FILE))
    with np.load(PRIOR_FILE, allow_pickle=False) as z:
        return ShapeBank.from_arrays(z)


def best_layout(bank: ShapeBank, names) -> str | None:
    """The packaged layout that names most of ``names`` (case-insensitive; ties: the later layout, the larger
    production sets come last), or None when none names any."""
    up = {str(n).upper() for n in names}
    best, hits = None, 0
    for lay in bank.layouts:
        k = sum(n.upper() in up for n in bank.marker_names[lay])
        if k and k >= hits:
            best, hits = lay, k
    return best


@dataclass(frozen=True)
class ShapeGaussian:
    """The prior of one take's skeleton and markers: ``mean`` (J + M, 3), the bank's ``samples``
    (B, J + M, 3) around it (NaN rows: no prior for that marker), and per row a floor covariance ``floor``
    (J + M, 3, 3). Rows 0..J-1 are bone offsets of the take's joints, rows J.. its markers."""

    mean: np.ndarray
    samples: np.ndarray
    floor: np.ndarray
    n_joints: int
    has: np.ndarray  # (J + M,) bool: a prior exists for the row
    layout: str | None = None  # the packaged layout the landmark rows come from

    def _cov(self, rows: np.ndarray, inflate=None) -> np.ndarray:
        d = (self.samples[:, rows] - self.mean[rows]).reshape(len(self.samples), -1)
        cov = d.T @ d / max(1, len(d) - 1)
        for k, r in enumerate(rows):
            cov[3 * k:3 * k + 3, 3 * k:3 * k + 3] += self.floor[r] * (1.0 if inflate is None else inflate[k])
        return cov

    def conditional_mean(self, known, values, wanted) -> np.ndarray:
        """(len(wanted), 3): the prior's mean of rows ``wanted`` given rows ``known`` at ``values``
        (len(known), 3) -- e.g. the bone offsets of joints no marker places, from the calibrated rest."""
        known, wanted = np.asarray(known, np.int64), np.asarray(wanted, np.int64)
        both = np.concatenate([wanted, known])
        cov = self._cov(both)
        nw = 3 * len(wanted)
        c_wk, c_kk = cov[:nw, nw:], cov[nw:, nw:]
        dz = (np.asarray(values, np.float64) - self.mean[known]).reshape(-1)
        return self.mean[wanted] + (c_wk @ np.linalg.solve(c_kk, dz)).reshape(-1, 3)

    def block(self, rows, inflate=None) -> tuple[np.ndarray, np.ndarray]:
        """``(mean (3n,), precision (3n, 3n))`` of the rows ``rows`` (indices into J + M, each with a prior):
        the marginal Gaussian over those rows, inverted; ``inflate`` (n,): each row's floor multiplied."""
        rows = np.asarray(rows, np.int64)
        prec = np.linalg.inv(self._cov(rows, inflate))
        return self.mean[rows].reshape(-1), 0.5 * (prec + prec.T)


def gaussian(joint_names, marker_names, marker_bones, *, floor: float = 0.005, bone_floor: float = 0.002,
             layout_names=None, exclude_bodies=(), bank: ShapeBank | None = None) -> ShapeGaussian | None:
    """The shape prior for a take's skeleton (``joint_names``, the bank's CMU names) and markers (``marker_names``;
    ``marker_bones`` (M,) joint indices, -1 unassigned): bone offsets of every joint, marker offsets of the markers
    the best-matching packaged layout names on the same bone. ``floor`` / ``bone_floor``: isotropic standard
    deviations (m) added to every marker / bone offset; the layout's placement ``sigma`` is added tangentially to
    the skin. ``layout_names``: the labels that choose the layout (default ``marker_names``; a take's own columns,
    not the network's markers appended to them). ``exclude_bodies``: bank bodies left out (tests and the
    leave-one-body-out check). None when the skeleton is not the bank's."""
    bank = bank or shape_bank()
    jn = list(joint_names)
    if sorted(jn) != sorted(bank.joint_names):
        return None
    keep = np.array([b not in set(exclude_bodies) for b in bank.body_names])
    jidx = np.array([bank.joint_names.index(n) for n in jn])
    n_j, n_m = len(jn), len(marker_names)
    b_count = int(keep.sum())
    samples = np.full((b_count, n_j + n_m, 3), np.nan)
    floor_c = np.zeros((n_j + n_m, 3, 3))
    samples[:, :n_j] = bank.bone_offsets[keep][:, jidx]
    floor_c[:n_j] = np.eye(3) * bone_floor ** 2
    lay = best_layout(bank, marker_names if layout_names is None else layout_names)
    if lay is not None:
        pos = {n.upper(): i for i, n in enumerate(bank.marker_names[lay])}
        for m, name in enumerate(marker_names):
            i = pos.get(str(name).upper())
            b = int(marker_bones[m])
            if i is None or b < 0 or bank.marker_bones[lay][i] != jn[b]:
                continue
            samples[:, n_j + m] = bank.marker_offsets[lay][keep, i]
            nrm = bank.marker_normals[lay][keep, i].mean(0)
            nrm /= max(np.linalg.norm(nrm), 1e-12)
            s = bank.marker_sigmas[lay][i]
            floor_c[n_j + m] = s ** 2 * (np.eye(3) - np.outer(nrm, nrm)) + np.eye(3) * floor ** 2
    has = np.isfinite(samples).all(axis=(0, 2))
    mean = np.where(has[:, None], np.nanmean(np.where(has[None, :, None], samples, 0.0), axis=0), np.nan)
    return ShapeGaussian(mean, samples, floor_c, n_j, has, lay)


#: a take conforms to the shape prior when the median leave-one-out discrepancy ``u`` of its landmarks after the
#: calibration with the prior is at most this (``u`` is chi-square with 3 degrees of freedom under the prior: median
#: 2.37). Measured: 1.0-2.1 on the 11 generated held-out takes, 4.7-21.4 on the 12 shared real captures the solver
#: gets a skeleton for (docs/mocap_solve.md)
CONFORMING_MEDIAN_U = 3.0


def discrepancy(prec: np.ndarray, dz: np.ndarray) -> np.ndarray:
    """Per row (3 numbers each) of a Gaussian with precision ``prec`` (3n, 3n) at ``dz`` = value - mean (3n,): its
    leave-one-out discrepancy ``u = g^T P_rr^-1 g`` with ``g = (P dz)_r`` -- the squared Mahalanobis distance of the
    row from the prior's prediction given every other row (chi-square, 3 degrees of freedom, under the prior)."""
    g = (prec @ dz).reshape(-1, 3)
    return np.array([g[k] @ np.linalg.solve(prec[3 * k:3 * k + 3, 3 * k:3 * k + 3], g[k]) for k in range(len(g))])


def robust_inflation(prec: np.ndarray, dz: np.ndarray, nu: float = 3.0, min_weight: float = 1e-3) -> np.ndarray:
    """Per row (3 numbers each) of a Gaussian with precision ``prec`` (3n, 3n) at ``dz`` = value - mean (3n,):
    the Student-t weight's inverse (the factor to inflate the row's floor by). Each row's leave-one-out
    discrepancy -- its value against the prior's prediction from every other row -- is
    ``u = g^T P_rr^-1 g`` with ``g = (P dz)_r``; the weight is ``(nu + 3) / (nu + u)``: a landmark the subject
    carries elsewhere than the bank's bodies (or a bone of other proportions) loses its prior instead of pulling
    the calibration off the markers."""
    u = discrepancy(prec, dz)
    w = np.clip((nu + 3.0) / (nu + u), min_weight, 1.0)
    return 1.0 / w
