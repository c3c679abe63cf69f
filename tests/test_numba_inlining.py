"""numba's inliner without its copies (_numba_inlining.py): installed on the releases it
was read against, it copies no block while inlining, and the code it inlines computes what
numba's own inliner's does."""

from __future__ import annotations

import copy

import numba
import numpy as np
import pytest
from numba.core import ir
from numba.core.inline_closurecall import InlineWorker

from safehull import _numba_inlining


@pytest.mark.parametrize(("version", "expected"), [
    ("0.58.1", False), ("0.59.0", True), ("0.61.2", True), ("0.68.1", True), ("0.68.0rc1", True),
    ("0.69.0", False), ("1.0.0", False), ("dev", False),
])  # fmt: skip
def test_it_applies_to_the_checked_releases_only(version, expected):
    assert _numba_inlining.applies(version, environ={}) is expected


@pytest.mark.parametrize(("value", "expected"), [("1", False), ("yes", False), ("0", True),
                                                 ("", True)])  # fmt: skip
def test_the_stock_inliner_can_be_asked_for(value, expected):
    environ = {_numba_inlining.STOCK_VARIABLE: value}
    assert _numba_inlining.applies("0.68.1", environ=environ) is expected


def test_installed_with_safehull_where_it_applies():
    installed = getattr(InlineWorker.inline_function, "_safehull_uncopied", False)
    assert installed is _numba_inlining.applies(numba.__version__)
    assert _numba_inlining.install() is installed  # idempotent
    assert "__deepcopy__" not in vars(ir.Block)  # only while a callee is handed over


def _nested():
    """A fresh top-level function over two levels of inline="always" callees with
    branches, loops, a tuple return and a free variable (a new dispatcher each call)."""
    scale = 3.0

    @numba.njit(inline="always")
    def leaf(a, b):
        if a > b:
            return a - b, 1
        return b * scale - a, 0

    @numba.njit(inline="always")
    def middle(x, i):
        s, n = 0.0, 0
        for k in range(x.shape[0]):
            d, up = leaf(x[k], x[i])
            s += d
            n += up
        return s / (1 + n)

    @numba.njit
    def top(x):
        out = np.empty_like(x)
        for i in range(x.shape[0]):
            out[i] = middle(x, i) if x[i] > 0 else -middle(x, (i + 1) % x.shape[0])
        return out

    return top


def _copied_blocks(compile_):
    """Blocks numba deep-copied (a new object returned) while ``compile_()`` ran."""
    made = []
    deepcopy = copy.deepcopy

    def counting(x, memo=None):
        out = deepcopy(x, memo)
        if isinstance(x, ir.Block) and out is not x:
            made.append(out)
        return out

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(copy, "deepcopy", counting)
        compile_()
    return len(made)


@pytest.mark.skipif(not _numba_inlining.applies(numba.__version__),
                    reason="not installed on this numba release")  # fmt: skip
def test_inlined_code_computes_what_numbas_own_inliner_gives(monkeypatch):
    x = np.random.default_rng(7).normal(size=(64,))
    ours = _nested()
    assert _copied_blocks(lambda: ours.compile("float64[:](float64[:])")) == 0
    stock = InlineWorker.inline_function._safehull_stock
    monkeypatch.setattr(InlineWorker, "inline_function", stock)
    theirs = _nested()
    assert _copied_blocks(lambda: theirs.compile("float64[:](float64[:])")) > 0
    assert np.array_equal(ours(x), theirs(x))
    assert np.array_equal(ours(-x), theirs(-x))
