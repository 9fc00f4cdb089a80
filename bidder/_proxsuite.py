"""Which proxsuite build this process uses: the portable one, for bit-for-bit runs.

proxsuite's wheel carries three builds (plain, AVX2, AVX-512) and picks the widest the
CPU has. The vectorised builds make plans depend on where the heap put their temporary
vectors: Eigen splits a vector at the vector-width boundary and sums the parts in an
order that depends on the address, and glibc only aligns to 16 bytes. Two fresh MPC
controllers in one process then drift apart in the last bits after a few dozen intervals
(measured on the paper scenario: 91 of 289 intervals differ). The plain build's 16-byte
vectors always match the heap's alignment, so its plans are a function of their inputs
alone; it costs about 20% of MPC time (``make bench`` prints both).

``PRICEMAKER_PROXSUITE_NATIVE=1`` keeps proxsuite's own choice (faster, not
reproducible across processes). The choice is made once per process, at the first
import of proxsuite, and must be made here: loading a second build aborts the process.
"""

from __future__ import annotations

import os
import sys
import types

__all__ = ["BUILD", "proxsuite"]


def _import():
    native = os.environ.get("PRICEMAKER_PROXSUITE_NATIVE", "") not in ("", "0")
    if "proxsuite" not in sys.modules and not native:
        # proxsuite's __init__ asks proxsuite.instructionset which build to load; answer
        # "none of the vectorised ones" before it asks.
        stub = types.ModuleType("proxsuite.instructionset")
        stub.has_AVX512F = stub.has_AVX2 = lambda: False  # type: ignore[attr-defined]
        sys.modules["proxsuite.instructionset"] = stub
    import proxsuite as module

    build = getattr(getattr(module, "_submodule", None), "__name__", "unknown").rsplit(".", 1)[-1]
    return module, build


proxsuite, BUILD = _import()
"""The proxsuite module, and the name of the build it loaded (``proxsuite_pywrap`` = plain)."""
