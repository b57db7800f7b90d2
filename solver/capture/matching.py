"""Which capture column feeds which model marker: the capture's (normalised) labels matched onto the model's marker
names, optionally through a user's YAML map; model markers the file lacks become occluded, unknown labels are ignored.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from occlu.core.capture import Capture
from occlu.core.errors import InputError
from occlu.core.marker_names import normalise_label, strip_prefix
from occlu.formats.c3d import MAX_COORD_M

MIN_MATCHED_FRACTION = 0.5
MIN_MATCHED_COUNT = 10


@dataclass
class MarkerMatch:
    """How the capture's columns feed the model's markers."""

    model_names: list[str]
    column: np.ndarray  # (M_model,) capture column per model marker, -1 where the file lacks it
    matched: list[tuple[str, str]]  # (file label, model name)
    unknown: list[str]  # file labels the model does not know (ignored)
    duplicates: list[str]  # file labels that map onto a model marker already taken (ignored)

    @property
    def missing(self) -> list[str]:
        return [n for n, c in zip(self.model_names, self.column) if c < 0]

    @property
    def n_matched(self) -> int:
        return int((self.column >= 0).sum())


def load_marker_map(path: str | os.PathLike) -> dict[str, str]:
    """A YAML map ``file label -> model marker name``: either a plain mapping or ``{markers: {...}}``.

    Keys are compared without subject prefixes and case-insensitively.
    """
    import yaml

    p = Path(path)
    if not p.exists():
        raise InputError(p, None, "file not found")
    try:
        data = yaml.safe_load(p.read_text())
    except UnicodeDecodeError:
        raise InputError(p, None, "not a text file (invalid UTF-8)") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else None
        raise InputError(p, where, "not valid YAML") from None
    if isinstance(data, dict) and "markers" in data:
        data = data["markers"]
    if not isinstance(data, dict) or not data:
        raise InputError(p, "markers", "expected a mapping 'file label: model marker name'")
    out = {}
    for k, v in data.items():
        if not isinstance(v, str) or not str(k).strip():
            raise InputError(p, str(k), "each entry must map a label to a marker name (a string)")
        out[strip_prefix(str(k)).upper()] = v.strip()
    return out


def match_markers(capture: Capture, model_names, marker_map: dict[str, str] | None = None, *,
                  min_fraction: float = MIN_MATCHED_FRACTION, min_count: int = MIN_MATCHED_COUNT,
                  map_path: str | None = None) -> MarkerMatch:
    """Match the capture's labels to ``model_names`` (aliases through :mod:`occlu.core.marker_names`).

    Raises InputError listing what matched when fewer than ``max(min_count, min_fraction * M)`` model markers
    (capped at M) are found, or when a map entry names a marker the model does not have.
    """
    model_names = list(model_names)
    index = {n.upper(): i for i, n in enumerate(model_names)}
    if marker_map:
        bad = sorted({v for v in marker_map.values() if v.upper() not in index})
        if bad:
            raise InputError(map_path, "markers", f"not markers of the model: {', '.join(bad)}")
    column = np.full(len(model_names), -1, dtype=np.int64)
    matched, unknown, dup = [], [], []
    for k, (label, name) in enumerate(zip(capture.labels, capture.marker_names)):
        target = None
        if marker_map:
            target = marker_map.get(strip_prefix(label).upper()) or marker_map.get(name.upper())
        if target is None:
            target = normalise_label(label)
        i = index.get(target.upper())
        if i is None:
            unknown.append(label)
        elif column[i] >= 0:
            dup.append(label)
        else:
            column[i] = k
            matched.append((label, model_names[i]))
    need = min(len(model_names), max(min_count, math.ceil(min_fraction * len(model_names))))
    match = MarkerMatch(model_names, column, matched, unknown, dup)
    if match.n_matched < need:
        got = ", ".join(m for _, m in matched) or "none"
        raise InputError(capture.source, "marker labels",
                         f"only {match.n_matched} of the model's {len(model_names)} markers found (need {need}); "
                         f"matched: {got}; use --marker-map for other label conventions")
    return match


def model_layout(capture: Capture, match: MarkerMatch) -> tuple[np.ndarray, np.ndarray]:
    """(observed (T, M, 3) float32 NaN where missing, visible (T, M)) in the model's marker order."""
    t, m = capture.n_frames, len(match.model_names)
    obs = np.full((t, m, 3), np.nan, dtype=np.float32)
    vis = np.zeros((t, m), dtype=bool)
    have = match.column >= 0
    obs[:, have] = capture.positions[:, match.column[have]]
    vis[:, have] = capture.visible[:, match.column[have]]
    with np.errstate(invalid="ignore"):  # non-finite or absurd samples (a corrupt file) are gaps, not inputs
        vis &= (np.abs(obs) <= MAX_COORD_M).all(axis=-1)
    obs[~vis] = np.nan
    return obs, vis
