"""The safe unpickler loads numpy pickles of every protocol (0-5) and still refuses anything that runs code."""

from __future__ import annotations

import io
import os
import pickle

import numpy as np
import pytest

from augment.safe_pickle import NumpyOnlyUnpickler
from datamodules.apollocar3d import ApolloDataError, load_car_model


def _arrays() -> dict:
    rng = np.random.default_rng(0)
    return {
        "vertices": rng.normal(size=(5, 3)),
        "faces": np.array([[1, 2, 3], [3, 4, 5]], dtype=np.int64),
        "f32_fortran": np.asfortranarray(rng.normal(size=(3, 4)).astype(np.float32)),
        "strided": np.arange(20, dtype=np.int16)[::3],
        "mask": np.array([True, False, True]),
        "text": np.array(["door", "trunk"]),
        "record": np.array([(1, 2.5)], dtype=[("id", "<i4"), ("w", "<f8")]),
        "scalar": np.float64(1.25),
        "zero_d": np.array(7, dtype=np.uint8),
        "car_type": b"2x",
    }


@pytest.mark.parametrize("protocol", range(6))
def test_numpy_pickles_of_every_protocol_load_exactly(protocol):
    obj = _arrays()
    back = NumpyOnlyUnpickler(io.BytesIO(pickle.dumps(obj, protocol=protocol))).load()
    assert set(back) == set(obj)
    for key, value in obj.items():
        if isinstance(value, np.ndarray | np.generic):
            assert back[key].dtype == value.dtype, key
            np.testing.assert_array_equal(back[key], value, err_msg=key)
        else:
            assert back[key] == value


@pytest.mark.parametrize("protocol", [2, 5])
def test_car_model_pkl_of_protocol(tmp_path, protocol):
    p = tmp_path / "m.pkl"
    doc = {
        "vertices": np.eye(3) + 1.0,
        "faces": np.array([[1, 2, 3]], dtype=np.int32),
        "car_type": "2x",
    }
    p.write_bytes(pickle.dumps(doc, protocol=protocol))
    model = load_car_model(p)
    np.testing.assert_array_equal(model.vertices, doc["vertices"])
    assert model.faces.tolist() == [[0, 1, 2]]


class _RunsCode:
    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class _OddCodec:
    def __reduce__(self):
        import _codecs

        return (_codecs.encode, ("x", "rot13"))


@pytest.mark.parametrize("protocol", range(6))
def test_code_is_still_refused_in_every_protocol(tmp_path, protocol):
    marker = tmp_path / "ran"
    for bad, what in ((_RunsCode(str(marker)), "refusing to load posix.system"), (_OddCodec(), "rot13")):
        with pytest.raises(pickle.UnpicklingError, match=what):
            NumpyOnlyUnpickler(io.BytesIO(pickle.dumps({"v": np.ones(2), "x": bad}, protocol=protocol))).load()
    assert not marker.exists()
    p = tmp_path / "evil.pkl"
    p.write_bytes(pickle.dumps({"vertices": _RunsCode(str(marker))}, protocol=protocol))
    with pytest.raises(ApolloDataError, match=rf"{p}: refused to unpickle: refusing to load posix.system"):
        load_car_model(p)
    assert not marker.exists()
