"""Untrusted files (docs/conventions.md): opening a file never runs code from it."""
from __future__ import annotations

import os
import pickle
import zipfile

import pytest
import torch

from occlu.core.errors import InputError
from solver.checkpoint import read_checkpoint


class _Payload:
    """Unpickling this calls ``open(marker, "w")``: a file appearing proves the pickle ran code."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_checkpoint_carrying_a_pickled_callable_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"format": "mocap-solve", "version": 1, "payload": _Payload(str(marker))}, evil)
    assert zipfile.is_zipfile(evil)
    with pytest.raises(InputError, match="not a mocap-solve checkpoint"):
        read_checkpoint(evil)
    assert not marker.exists()
    # the same payload does run through a plain unpickler: the test's payload is real
    with open(tmp_path / "plain.pkl", "wb") as fh:
        pickle.dump(_Payload(str(marker)), fh)
    with open(tmp_path / "plain.pkl", "rb") as fh:
        pickle.load(fh).close()
    assert marker.exists()
    os.unlink(marker)
