"""numba's inliner without its copies of a callee it has just built: half of a first
compilation of the loop, with the same machine code.

A function compiled with ``inline="always"`` is inlined by numba at each call site
(``InlineWorker.inline_function``): it builds the callee's IR afresh (its own inlined
callees inside) and hands it to ``inline_ir``, which first copies it, block by block with
``copy.deepcopy``, twice (once to mutate, once to return an unmutated copy that no caller
of numba's reads). Each block's copy carries a copy of the callee's whole scope, every
variable of it, so a call site costs blocks x variables, and the nesting repeats it at
every level (reported upstream: github.com/numba/numba/issues/8989 and /9204). Profiled,
these copies were 64 % of the first compilation of ``sim.loop.run_steps`` (757 of 1187 s
under the profiler).

The IR that ``inline_function`` passes on is its own: built for this call site, used once,
and dropped. :func:`install` therefore makes ``inline_function`` hand it over without the
copies (a block deep-copied during that hand-over is the block itself); numba's IR passes
and typing see the same statements, so the code is the same (tests/test_numba_inlining.py
compiles nested inlined functions both ways; every paper case's arrays stay bit-identical).
Measured on the 2-core box, the loop's first compilation for paper-ecbf: 462 s stock,
230 s so, the 15 arrays of the log equal.

Installed only on the numba releases it was read against (:data:`CHECKED_NUMBA`): a later
numba may cache a callee's IR and rely on the copy (a fix proposed upstream does), and then
keeps its own inliner. ``SAFEHULL_NUMBA_STOCK_INLINER=1`` keeps it on any release.
"""

from __future__ import annotations

import os

#: numba releases (major, minor) whose inliner this was read against: 0.59 to 0.68.
CHECKED_NUMBA = ((0, 59), (0, 68))
#: Set to 1: numba's own inliner, with its copies.
STOCK_VARIABLE = "SAFEHULL_NUMBA_STOCK_INLINER"


def _release(version: str) -> tuple[int, int]:
    major, minor = version.split(".")[:2]
    return int(major), int("".join(c for c in minor if c.isdigit()) or 0)


def applies(version: str, environ=os.environ) -> bool:
    """Whether :func:`install` changes numba ``version``'s inliner (a checked release, and
    the stock inliner not asked for)."""
    if environ.get(STOCK_VARIABLE, "").strip() not in ("", "0"):
        return False
    low, high = CHECKED_NUMBA
    try:
        return low <= _release(version) <= high
    except ValueError:
        return False


def _itself(block, memo):
    return block


def install() -> bool:
    """Make numba's ``InlineWorker.inline_function`` pass its fresh callee IR on uncopied
    (where :func:`applies`); True if installed (now or before)."""
    import numba
    from numba.core import ir
    from numba.core.inline_closurecall import InlineWorker

    if getattr(InlineWorker.inline_function, "_safehull_uncopied", False):
        return True
    if not applies(numba.__version__) or "__deepcopy__" in vars(ir.Block):
        return False

    def inline_function(self, caller_ir, block, i, function, arg_typs=None):
        callee_ir = self.run_untyped_passes(function)
        # numba compiles under its global compiler lock: no other block is deep-copied
        # while the class attribute stands.
        before = vars(ir.Block).get("__deepcopy__")
        ir.Block.__deepcopy__ = _itself
        try:
            return self.inline_ir(caller_ir, block, i, callee_ir,
                                  function.__code__.co_freevars, arg_typs=arg_typs)  # fmt: skip
        finally:
            if before is None:
                del ir.Block.__deepcopy__
            else:
                ir.Block.__deepcopy__ = before

    inline_function.__doc__ = InlineWorker.inline_function.__doc__
    inline_function._safehull_stock = InlineWorker.inline_function
    inline_function._safehull_uncopied = True
    InlineWorker.inline_function = inline_function
    return True
