"""Tests of featdet._pages: NumPy's huge-page request is off inside small_pages, restored after."""

from __future__ import annotations

import numpy as np
import pytest

import featdet
from featdet import _pages


@pytest.fixture
def setter():
    fn = _pages._setter()
    if fn is None:
        pytest.skip("this NumPy has no _set_madvise_hugepage")
    original = fn(True)
    yield fn
    fn(original)


def test_small_pages_turns_huge_pages_off_and_restores(setter, monkeypatch):
    monkeypatch.delenv(_pages.ENV_VAR, raising=False)
    with _pages.small_pages():
        assert setter(False) is False  # off inside (the setter returns the setting it replaces)
        with _pages.small_pages():  # nested: still off, and the outer block's setting comes back
            assert setter(False) is False
        assert setter(False) is False
    assert setter(True) is True  # restored
    with pytest.raises(RuntimeError):
        with _pages.small_pages():
            raise RuntimeError("boom")
    assert setter(True) is True  # restored after an error too


def test_env_keeps_numpy_huge_pages(setter, monkeypatch):
    monkeypatch.setenv(_pages.ENV_VAR, "1")
    with _pages.small_pages():
        assert setter(True) is True  # left on


def test_detect_runs_with_small_pages(monkeypatch):
    monkeypatch.delenv(_pages.ENV_VAR, raising=False)
    calls = []

    def fake(enabled):  # NumPy's setter: records each call, returns the setting replaced
        calls.append(enabled)
        return True if len(calls) == 1 else False

    monkeypatch.setattr(_pages, "_setter", lambda: fake)
    pts = np.random.default_rng(0).random((500, 3))
    pts[:, 2] = 0.0
    r = featdet.detect(pts)
    assert r.feature.shape == (500,)
    assert calls == [False, True]  # off for the detection, then NumPy's setting back
