"""The Examples of the main entry points' docstrings run as written (doctest), and those
docstrings have the numpy-style sections the API reference renders."""

from __future__ import annotations

import doctest

import matplotlib
import pytest

import evs

matplotlib.use("Agg")

ENTRY_POINTS = [evs.simulate, evs.sweep, evs.load_trajectory]


@pytest.mark.parametrize("func", ENTRY_POINTS, ids=lambda f: f.__name__)
def test_numpy_sections(func: object) -> None:
    doc = func.__doc__ or ""
    for section in ("Returns\n    -------", "Examples\n    --------"):
        assert section in doc, f"{func.__name__} lacks {section.split()[0]}"


@pytest.mark.parametrize("func", ENTRY_POINTS, ids=lambda f: f.__name__)
def test_examples_run(func: object, tmp_path: object, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # type: ignore[arg-type]
    finder = doctest.DocTestFinder()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for test in finder.find(func, func.__name__, globs={}):  # type: ignore[attr-defined]
        runner.run(test)
    assert runner.failures == 0
    assert runner.tries >= 2
