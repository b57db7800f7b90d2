import hashlib
import json

import h5py
import numpy as np
import pytest

from occlu.core.errors import InputError
from occlu.formats import hdf5 as H
from occlu.pipeline import export as E
from occlu.pipeline import parts as P


M, J = 5, 4


def _header(**kw):
    return H.DatasetHeader(marker_names=[f"m{i}" for i in range(M)], joint_names=["Hips", "A", "B", "C"],
                           joint_parents=[-1, 0, 1, 1], rig_yaml={"rig8": "version: 1\ncameras: []\n"},
                           generator_version="0.1.0", config="seed: 3\n", extra_attrs={"seed": np.uint64(3)}, **kw)


def _record(name, t, seed):
    rng = np.random.default_rng(seed)
    markers = rng.normal(size=(t, M, 3))
    visible = rng.random((t, M)) > 0.2
    observed = np.where(visible[..., None], markers, np.nan)
    shifted = visible & (rng.random((t, M)) > 0.9)
    return H.SequenceRecord(
        name=name, markers=markers, observed=observed, visible=visible,
        camera_count=rng.integers(0, 9, size=(t, M)), shifted=shifted, joints=rng.normal(size=(t, J, 3)),
        joint_rotations=np.broadcast_to(np.eye(3), (t, J, 3, 3)), fps=120.0, source=f"/data/{name}.bvh",
        layout="rig8", body={"height": 0.5, "gender": 0.25}, seed=seed)


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_roundtrip_schema(tmp_path):
    recs = [_record("walk", 1500, 1), _record("run", 7, 2), _record("empty", 0, 3)]
    out = H.write_dataset(tmp_path / "d.h5", _header(), recs)
    assert not (tmp_path / "d.h5.tmp").exists()
    with H.open_dataset(out) as ds:
        assert len(ds) == 3 and ds.num_frames == 1507
        assert ds.sequence_names == ["walk", "run", "empty"]
        assert ds.units == "m" and ds.up_axis == "Z" and ds.rig_yaml == {"rig8": "version: 1\ncameras: []\n"}
        assert ds.marker_names[0] == "m0" and list(ds.joint_parents) == [-1, 0, 1, 1]
        assert ds.config == "seed: 3\n" and int(ds.attrs["seed"]) == 3
        s = ds["run"]
        assert (s.start, s.length, s.fps, s.seed, s.layout) == (1500, 7, 120.0, 2, "rig8")
        assert s.body == {"gender": 0.25, "height": 0.5}
        np.testing.assert_array_equal(s.markers, recs[1].markers.astype(np.float32))
        np.testing.assert_array_equal(s.visible, recs[1].visible)
        np.testing.assert_array_equal(np.isnan(s.observed).any(-1), ~recs[1].visible)
        np.testing.assert_array_equal(ds[0].read_field("camera_count", slice(10, 20)), recs[0].camera_count[10:20])
        assert ds[-1].length == 0 and ds[-1].markers.shape == (0, M, 3)
        with pytest.raises(InputError):
            ds["nope"]
    with h5py.File(out, "r") as f:  # the on-disk layout itself
        assert f["markers"].dtype == np.float32 and f["camera_count"].dtype == np.uint8
        assert f["visible"].dtype == bool and f["joint_rotations"].shape == (1507, J, 3, 3)
        assert f["markers"].chunks == (1024, M, 3) and f["markers"].compression == "gzip" and f["markers"].shuffle
        assert f["markers"].maxshape[0] is None and isinstance(f["sequences"], h5py.Group)
        assert f["sequences/start"].dtype == np.int64 and f["sequences/seed"].dtype == np.uint64
        assert json.loads(f["sequences/body"][0].decode()) == {"gender": 0.25, "height": 0.5}
        assert list(f["sequences"]) == list(H.SEQUENCE_FIELDS) and list(f)[:-1] == list(H.FRAME_FIELDS)
        assert all(f[k].dtype == np.dtype(dt) for k, (dt, _) in H.FRAME_FIELDS.items())
        assert set(H.REQUIRED_ATTRS) | {H.ATTR_SCHEMA_VERSION} <= set(f.attrs)


def test_reader_frames_and_table(tmp_path):
    recs = [_record("walk", 30, 1), _record("run", 12, 2)]
    out = H.write_dataset(tmp_path / "d.h5", _header(), recs)
    with H.open_dataset(out) as ds:
        np.testing.assert_array_equal(ds.read_field("visible"), np.concatenate([r.visible for r in recs]))
        np.testing.assert_array_equal(ds.read_field("markers", slice(28, 33)),
                                      np.concatenate([r.markers for r in recs])[28:33].astype(np.float32))
        with pytest.raises(KeyError):
            ds.read_field("sequences")
        t = ds.sequence_table()
        assert list(t["start"]) == [0, 30] and list(t["length"]) == [30, 12] and t["start"].dtype == np.int64
        assert list(t["name"]) == ["walk", "run"] and list(t["layout"]) == ["rig8", "rig8"]
        assert list(t["fps"]) == [120.0, 120.0] and list(t["seed"]) == [1, 2]
        t["start"][0] = 99  # a copy: the dataset is unchanged
        assert ds[0].start == 0
    with H.open_file(out) as f:  # the lenient low-level helpers read the same table and frames
        cols = H.read_sequence_table(f, out, 42)
        assert list(cols["start"]) == [0, 30] and list(cols["source"]) == ["/data/walk.bvh", "/data/run.bvh"]
        assert H.check_frame_datasets(f, out, H.FRAME_FIELDS) == (42, M, J)
        got = H.read_frame_range(f, 30, 42, ("joints", "no_such_field"))
        assert list(got) == ["joints"]
        np.testing.assert_array_equal(got["joints"], recs[1].joints.astype(np.float32))
    assert H.as_names(np.array([b"a", b"b"])) == ["a", "b"] and H.as_names('["x", "y"]') == ["x", "y"]
    assert H.as_names("p q") == ["p", "q"] and H.as_text(None, "m") == "m" and H.as_text(b"Z") == "Z"


def test_same_inputs_bit_identical(tmp_path):
    recs = [_record("a", 900, 1), _record("b", 1300, 2)]
    a = H.write_dataset(tmp_path / "a.h5", _header(), recs)
    b = H.write_dataset(tmp_path / "b.h5", _header(), recs)
    assert _sha(a) == _sha(b)


def test_exception_leaves_nothing(tmp_path):
    target = tmp_path / "out.h5"
    with pytest.raises(RuntimeError):
        with H.DatasetWriter(target, _header()) as w:
            w.append(_record("a", 10, 1))
            raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []
    with H.DatasetWriter(target, _header()) as w:
        w.append(_record("a", 10, 1))
        with pytest.raises(ValueError):
            w.append(_record("a", 10, 1))  # duplicate name
        assert not target.exists()  # only the temp name exists while writing
    assert target.exists()


def test_parts_resume_and_merge(tmp_path):
    out = tmp_path / "data.h5"
    parts = tmp_path / "data.h5.parts"
    ids = ["cmu/01_01", "cmu/02_01", "builtin/walk"]
    recs = {i: _record(i.replace("/", "_"), 50 + k, k) for k, i in enumerate(ids)}
    # first run "interrupted" after two sequences
    for i in ids[:2]:
        P.write_part(parts, i, recs[i])
    assert [P.part_exists(parts, i) for i in ids] == [True, True, False]
    with pytest.raises(InputError):
        P.merge_parts(parts, out, _header(), ids)
    assert not out.exists()
    # rerun: skip finished ones
    done = [i for i in ids if not P.part_exists(parts, i)]
    assert done == ["builtin/walk"]
    for i in done:
        P.write_part(parts, i, recs[i])
    assert not list(parts.glob("*.tmp"))
    P.merge_parts(parts, out, _header(), ids)
    direct = H.write_dataset(tmp_path / "direct.h5", _header(), [recs[i] for i in ids])
    assert _sha(out) == _sha(direct)
    with H.open_dataset(out) as ds:
        assert ds.sequence_names == [recs[i].name for i in ids]
    P.merge_parts(parts, tmp_path / "again.h5", _header(), ids, remove_parts=True)
    assert not parts.exists()


def test_validation_errors(tmp_path):
    p = H.write_dataset(tmp_path / "d.h5", _header(), [_record("a", 20, 1)])
    with h5py.File(p, "a") as f:
        del f.attrs["up_axis"]
    with pytest.raises(InputError) as ei:
        H.open_dataset(p)
    assert str(ei.value) == f"{p}: up_axis: missing attribute"
    p2 = H.write_dataset(tmp_path / "e.h5", _header(), [_record("a", 20, 1)])
    with h5py.File(p2, "a") as f:
        del f["shifted"]
    with pytest.raises(InputError, match="shifted: missing dataset"):
        H.open_dataset(p2)
    p3 = H.write_dataset(tmp_path / "g.h5", _header(), [_record("a", 20, 1)])
    with h5py.File(p3, "a") as f:
        f.attrs["marker_names"] = np.array(["x", "y"], dtype=h5py.string_dtype())
    with pytest.raises(InputError, match="markers: shape"):
        H.open_dataset(p3)
    (tmp_path / "junk.h5").write_text("nope")
    with pytest.raises(InputError, match="not an HDF5 file"):
        H.open_dataset(tmp_path / "junk.h5")
    with pytest.raises(InputError, match="no such dataset file"):
        H.open_dataset(tmp_path / "missing.h5")


def test_openmocap_export(tmp_path):
    rec = _record("walk", 30, 4)
    p = H.write_dataset(tmp_path / "d.h5", _header(), [rec])
    with H.open_dataset(p) as ds:
        (f,) = E.export_openmocap(ds, tmp_path / "npz")
    z = np.load(f)
    assert sorted(z.files) == ["J_R", "J_t", "M", "M1"]
    assert z["M"].shape == (30, M, 3) and z["J_R"].shape == (30, J, 3, 3)
    assert not np.isnan(z["M1"]).any()
    np.testing.assert_array_equal(z["M1"][~rec.visible], 0.0)
    np.testing.assert_array_equal(z["M1"][rec.visible], rec.observed[rec.visible].astype(np.float32))


def test_c3d_export(tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    rec = _record("walk", 40, 5)
    p = H.write_dataset(tmp_path / "d.h5", _header(), [rec])
    with H.open_dataset(p) as ds:
        (f,) = E.export_c3d(ds, tmp_path / "c3d")
    assert sorted(x.name for x in (tmp_path / "c3d").iterdir()) == ["walk.c3d"]  # no temp file left
    c = ezc3d.c3d(str(f))
    pt = c["parameters"]["POINT"]
    assert pt["LABELS"]["value"] == [f"m{i}" for i in range(M)]
    assert pt["UNITS"]["value"] == ["mm"] and pt["Y_SCREEN"]["value"] == ["+Z"]
    assert c["header"]["points"]["frame_rate"] == 120.0
    xyz = c["data"]["points"][:3].transpose(2, 1, 0)
    res = c["data"]["meta_points"]["residuals"][0].T
    np.testing.assert_array_equal(np.isnan(xyz).any(-1), ~rec.visible)
    np.testing.assert_array_equal(res < 0, ~rec.visible)
    np.testing.assert_allclose(xyz[rec.visible] / 1000.0, rec.observed[rec.visible], atol=1e-6)


def test_c3d_write_rejects_bad_input(tmp_path):
    pytest.importorskip("ezc3d")
    from occlu.formats.c3d import write_c3d
    with pytest.raises(InputError, match="POINT:LABELS"):
        write_c3d(tmp_path / "a.c3d", np.zeros((3, 2, 3)), ["A", "A"], 100.0)
    with pytest.raises(InputError, match="POINT:RATE"):
        write_c3d(tmp_path / "a.c3d", np.zeros((3, 2, 3)), ["A", "B"], 0.0)
    assert not list(tmp_path.iterdir())
