"""Shared fixtures. The raw AEMO reports live outside the project: PRICEMAKER_AEMO_DIR, else
../shared/data/aemo beside the checkout, else /work/shared/data/aemo (this workplace);
tests that need them skip, saying so, when none is there."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# CI runs the same examples every time (a red CI must be reproducible); local runs explore.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

REPO = Path(__file__).resolve().parents[1]
_CANDIDATES = [REPO.parent / "shared" / "data" / "aemo", Path("/work/shared/data/aemo")]
AEMO_DIR = Path(os.environ.get("PRICEMAKER_AEMO_DIR") or next(
    (p for p in _CANDIDATES if (p / "PUBLIC_PRICES").is_dir()), _CANDIDATES[0]))
PAPER_CONFIG = REPO / "configs" / "paper.yaml"


@pytest.fixture(scope="session")
def aemo_dir() -> Path:
    if not (AEMO_DIR / "PUBLIC_PRICES").is_dir():
        pytest.skip(f"raw AEMO reports not found at {AEMO_DIR} "
                    "(set PRICEMAKER_AEMO_DIR to the folder holding PUBLIC_PRICES/)")
    return AEMO_DIR


@pytest.fixture(scope="session")
def paper_config():
    from foundation.config import load_config

    return load_config(PAPER_CONFIG)


@pytest.fixture(scope="session")
def paper_run(paper_config, tmp_path_factory):
    """The paper's MPC run, every MPC problem recorded, outputs written to a temp dir."""
    from pricemaker.simulate import simulate

    out = tmp_path_factory.mktemp("paper-mpc")
    result = simulate(paper_config, "mpc", out, record=True)
    return result, out
