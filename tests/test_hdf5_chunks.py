"""DatasetWriter writes per-frame datasets in whole, aligned chunks (issue 13): each chunk is compressed once,
whatever the sequence lengths, and the file holds exactly the appended frames."""
from __future__ import annotations

import h5py
import numpy as np

from occlu.formats import hdf5 as H

M, J = 3, 2


def _record(name, t, seed):
    rng = np.random.default_rng(seed)
    markers = rng.normal(size=(t, M, 3)).astype(np.float32)
    visible = rng.random((t, M)) > 0.3
    return H.SequenceRecord(name=name, markers=markers, observed=np.where(visible[..., None], markers, np.nan),
                            visible=visible, camera_count=rng.integers(0, 9, size=(t, M)),
                            shifted=visible & (rng.random((t, M)) > 0.8), joints=rng.normal(size=(t, J, 3)),
                            joint_rotations=rng.normal(size=(t, J, 3, 3)), fps=60.0, seed=seed)


def test_frames_of_sequences_of_any_length_land_in_whole_chunks(tmp_path, monkeypatch):
    header = H.DatasetHeader(marker_names=["a", "b", "c"], joint_names=["r", "c"], joint_parents=[-1, 0])
    lengths = [5, 0, 3, 16, 1, 7, 29, 2]  # shorter than, equal to and spanning several chunks of 8
    records = [_record(f"s{i}", n, i) for i, n in enumerate(lengths)]
    writes = []
    put = H.DatasetWriter._put

    def recording(self, arrays, n):
        writes.append((self._written, n))
        put(self, arrays, n)

    monkeypatch.setattr(H.DatasetWriter, "_put", recording)
    with H.DatasetWriter(tmp_path / "d.h5", header, chunk_frames=8) as w:
        for rec in records:
            w.append(rec)
            assert w.num_frames == sum(r.num_frames for r in records[:records.index(rec) + 1])
    total = sum(lengths)
    # every write starts on a chunk boundary and is whole chunks, but for the last one
    assert all(a % 8 == 0 for a, _ in writes) and all(n % 8 == 0 for _, n in writes[:-1])
    assert sum(n for _, n in writes) == total
    with h5py.File(tmp_path / "d.h5") as f:
        for name in H.FRAME_FIELDS:
            want = np.concatenate([np.asarray(getattr(r, name)).astype(f[name].dtype) for r in records])
            np.testing.assert_array_equal(f[name][:], want)
            assert f[name].id.get_num_chunks() == -(-total // 8)
        np.testing.assert_array_equal(f["sequences/start"][:], np.cumsum([0] + lengths[:-1]))
        np.testing.assert_array_equal(f["sequences/length"][:], lengths)
