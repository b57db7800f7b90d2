"""Marker layouts against the real captures labelled with their names: distances between markers on one segment
(occlu.analysis.layout_check). Real data: skipped cleanly without ../shared/data."""
from __future__ import annotations

import numpy as np
import pytest

from occlu.analysis.layout_check import (SCALE_MM, capture_pair_distances, check_table, layout_pair_distances,
                                         same_segment_pairs)
from occlu.core.marker_names import normalise_labels
from occlu.markers.layout import load_layout


def _capture(shared_data, rel):
    from occlu.formats import load_capture

    p = shared_data / rel
    if not p.exists():
        pytest.skip(f"{p} not found")
    c = load_capture(p)
    return c, normalise_labels(c.marker_names)


def test_pairs_are_on_one_bone_and_a_scale_pair_gives_400():
    lay = load_layout("production56")
    bone = {r.name: r.bone for r in lay.rules}
    pairs = same_segment_pairs(lay)
    assert ("LHIP", "LKNE") in pairs and ("LIHAND", "LOHAND") in pairs and ("LBHD", "LFHD") in pairs
    assert all(bone[a] == bone[b] for a, b in pairs)
    assert ("RIHAND", "ROHAND") not in pairs          # averaged into its left twin
    # a synthetic "capture": two frames, the shank 0.5 m, a thigh pair 0.25 m apart -> 200 per 400 mm of shank
    names = ["LKNE", "LANK", "LHIP"]
    x = np.array([[[0, 0, 0.5], [0, 0, 0.0], [0, 0, 0.75]]] * 2)
    d = capture_pair_distances(x, np.ones((2, 3), bool), names, [("LHIP", "LKNE"), ("LHIP", "LTOE")])
    assert d[("LHIP", "LKNE")] == pytest.approx(0.25 / 0.5 * SCALE_MM)
    assert np.isnan(d[("LHIP", "LTOE")])


def test_production_layout_matches_the_production_captures(shared_data):
    """The production set's own conventions, measured on squat.c3d and the SFU jog: LHIP on the lateral thigh
    (19-22 cm above LKNE per 40 cm of shank; the trochanter rule put it 31 cm above), IHAND with IWR on the
    little-finger side, the hand markers 7 cm apart (the old rules: 2.7 cm), head markers round the head."""
    caps = [_capture(shared_data, "c3d/nimblephysics/squat.c3d"), _capture(shared_data, "sfu/0005_Jogging001.txt")]
    lay = load_layout("production53")
    pairs = [("LHIP", "LKNE"), ("LHIP", "LKNI"), ("LBHD", "LFHD"), ("LBWT", "RBWT"), ("LFHD", "RFHD"),
             ("LIHAND", "LIWR"), ("LIHAND", "LOHAND"), ("LOHAND", "LOWR")]
    mean, _ = layout_pair_distances(lay, bodies=4, pairs=pairs)
    real = [capture_pair_distances(c.positions, c.visible, n, pairs) for c, n in caps]
    for pair in pairs[:5]:
        for r in real:
            assert abs(mean[pair] / r[pair] - 1) < 0.3, (pair, mean[pair], r[pair])
    sfu = real[1]   # squat's hand markers sit 20 cm apart: another placement; the SFU take's are the usual ones
    for pair in pairs[5:]:
        assert abs(mean[pair] / sfu[pair] - 1) < 0.15, (pair, mean[pair], sfu[pair])
    for c, n in caps:  # in both takes the inner hand marker is nearer the inner wrist marker than the outer
        ix = {k: i for i, k in enumerate(n)}
        for s in "LR":
            seen = c.visible[:, [ix[s + "IHAND"], ix[s + "IWR"], ix[s + "OWR"]]].all(axis=1)
            p = c.positions[seen]
            d_in = np.median(np.linalg.norm(p[:, ix[s + "IHAND"]] - p[:, ix[s + "IWR"]], axis=-1))
            d_out = np.median(np.linalg.norm(p[:, ix[s + "IHAND"]] - p[:, ix[s + "OWR"]], axis=-1))
            assert d_in < d_out, (s, d_in, d_out)


def test_cmu_layout_matches_the_cmu_captures(shared_data):
    """CMU's back waist markers 9 cm apart (the production ones 18-20 cm), its wrist markers the ends of a bar."""
    caps = [_capture(shared_data, "c3d/nimblephysics/cmu_02_05.c3d"), _capture(shared_data, "c3d/mocaprecovery/85_02.c3d")]
    lay = load_layout("cmu41")
    pairs = [("LBWT", "RBWT"), ("LWRA", "LWRB"), ("LFHD", "RFHD"), ("LBHD", "LFHD")]
    mean, _ = layout_pair_distances(lay, bodies=4, pairs=pairs)
    real = [capture_pair_distances(c.positions, c.visible, n, pairs) for c, n in caps]
    for pair in pairs:
        for r in real:
            assert abs(mean[pair] / r[pair] - 1) < 0.3, (pair, mean[pair], r[pair])


def test_check_table_lists_every_pair_the_capture_has(shared_data):
    c, _ = _capture(shared_data, "sfu/0005_Jogging001.txt")
    table = check_table(load_layout("production53"), {"sfu": c}, bodies=2)
    lines = table.splitlines()
    assert lines[0].startswith("| pair | sfu |") and any(line.startswith("| LHIP-LKNE |") for line in lines)
    assert all(line.count("|") == 5 for line in lines)
