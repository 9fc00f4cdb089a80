"""docs/controllers.md's worked example, run from the page: a new controller is its module
and one ControllerSpec, and then every loop takes it."""

from __future__ import annotations

import dataclasses
import re
import sys
import types
from datetime import datetime

import msgspec
import pytest

from bidder import registry
from tests.conftest import REPO


def _blocks() -> list[str]:
    text = (REPO / "docs" / "controllers.md").read_text()
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


@pytest.fixture
def quartile():
    module_code, spec_code = _blocks()
    module = types.ModuleType("bidder.quartile")
    sys.modules["bidder.quartile"] = module  # (before it runs: its dataclass looks it up)
    exec(compile(module_code, "docs/controllers.md (module)", "exec"), module.__dict__)
    exec(compile(spec_code, "docs/controllers.md (spec)", "exec"), vars(registry))
    try:
        yield registry.SPECS["quartile"]
    finally:
        registry.SPECS.pop("quartile", None)
        vars(registry).pop("_quartile", None)
        sys.modules.pop("bidder.quartile", None)


def test_the_docs_example_is_a_whole_controller(quartile, paper_config) -> None:
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import controller_for, run_simulation

    assert quartile.learns == "none" and registry.describe("quartile") == {
        "learns": "none", "supervisor": ""}
    cfg = msgspec.structs.replace(
        paper_config, data=msgspec.structs.replace(paper_config.data, end=datetime(2018, 6, 4)))
    scenario = build_scenario(cfg)
    result = run_simulation(scenario, controller_for("quartile", scenario))
    s = result.summary
    assert s["controller"] == "quartile" and s["learns"] == "none"
    assert s["trades"] > 10 and s["violations_after_shield"] == 0
    assert any(r.dispatched_power_mw > 0 for r in result.records)
    assert any(r.dispatched_power_mw < 0 for r in result.records)
    mpc = run_simulation(scenario, controller_for("mpc", scenario)).summary
    assert mpc["revenue_per_day_aud"] > s["revenue_per_day_aud"]


def test_a_name_is_registered_once() -> None:
    spec = registry.SPECS["mpc"]
    with pytest.raises(ValueError, match="registered twice"):
        registry.register(spec)
    with pytest.raises(ValueError, match="supervisor 'nobody' is not registered"):
        registry.register(dataclasses.replace(spec, name="x", supervisor="nobody"))
    assert "x" not in registry.SPECS
