"""Which PIQP build this process uses: the portable one, for bit-for-bit runs.

PIQP's wheel, like proxsuite's (:mod:`bidder._proxsuite`), carries a plain, an AVX2 and
an AVX-512 build and loads the widest the CPU has. Both are Eigen underneath, whose
vectorised paths can sum in an order that depends on where the heap put a vector; the
plain build's 16-byte vectors always match glibc's alignment, so its solutions are a
function of their inputs alone, and it is no slower at the MPC's sizes (measured at
H = 288: 0.87 ms plain, 0.92-1.13 ms AVX-512). ``PRICEMAKER_PIQP_NATIVE=1`` keeps
PIQP's own choice.
"""

from __future__ import annotations

import os
import sys
import types

__all__ = ["BUILD", "piqp"]


def _import():
    native = os.environ.get("PRICEMAKER_PIQP_NATIVE", "") not in ("", "0")
    if "piqp" not in sys.modules and not native:
        # piqp's __init__ asks piqp.instruction_set which build to load; answer "none of
        # the vectorised ones" before it asks.
        stub = types.ModuleType("piqp.instruction_set")
        stub.avx2 = stub.avx512f = False  # type: ignore[attr-defined]
        sys.modules["piqp.instruction_set"] = stub
    import piqp as module

    build = module.SparseSolver.__module__.rsplit(".", 1)[-1]
    return module, build


piqp, BUILD = _import()
"""The piqp module, and the name of the build it loaded (``piqp_python`` = plain)."""
