from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from foundation.config import ConfigError, load_config
from tests.conftest import PAPER_CONFIG


def test_paper_config_is_the_papers_setting(paper_config):
    c = paper_config
    assert (c.data.region, c.data.resolution_min) == ("SA1", 30)
    assert str(c.data.start) == "2018-06-02 00:00:00" and str(c.data.end) == "2018-10-01 00:00:00"
    offers = [(o.power_mw, o.price_aud_per_mwh) for o in c.market.offers]
    assert len(offers) == 32 and sum(q for q, _ in offers) == 2703
    assert offers[0] == (200, 5) and offers[-1] == (100, 97)
    b = c.battery
    assert (b.energy_capacity_mwh, b.max_discharge_mw, b.max_charge_mw) == (1029, 300, 300)
    assert (b.charge_efficiency, b.discharge_efficiency, b.initial_soe_mwh) == (1.0, 1.0, 0.0)
    assert c.mpc.horizon == 48 and c.mpc.forecast == "no_battery_clearing_price"
    assert c.market.battery_load_rule == "add_to_demand" and c.accounting == "corrected"


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


def _with(old: str, new: str, tmp_path: Path) -> Path:
    text = PAPER_CONFIG.read_text()
    assert old in text
    return _write(tmp_path, text.replace(old, new, 1))


@pytest.mark.parametrize(("old", "new", "message"), [
    ("  initial_soe_mwh: 0 ", "  initial_soe_mwh: 0\n  colour: red ",
     r"unknown field `colour` - at `\$.battery`"),
    ("seed: 0", "seed: 0\nsede: 1", r"unknown field `sede`"),
    ("horizon: 48", "horizon: 0", r"Expected `int` >= 1 - at `\$.mpc.horizon`"),
    ("charge_efficiency: 1.0", "charge_efficiency: 1.5", r"<= 1.0 - at `\$.battery.charge_efficiency`"),
    ("initial_soe_mwh: 0 ", "initial_soe_mwh: 2000 ", r"initial_soe_mwh \(2000.0\) must lie in"),
    ("end: 2018-10-01T00:00:00", "end: 2018-05-01T00:00:00", r"data.end .* is before data.start"),
    ("region: SA1", "region: XX1", r"Invalid enum value 'XX1' - at `\$.data.region`"),
    ("{power_mw: 200, price_aud_per_mwh: 5}", "{power_mw: -200, price_aud_per_mwh: 5}",
     r"Expected `float` > 0.0 - at `\$.market.offers\[0\].power_mw`"),
    ("accounting: corrected", "accounting: fathful", r"Invalid enum value 'fathful'"),
])
def test_bad_configs_are_rejected_with_where_and_why(tmp_path, old, new, message):
    with pytest.raises(ConfigError, match=message):
        load_config(_with(old, new, tmp_path))


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="c.yaml"):
        load_config(_write(tmp_path, "name: [unclosed"))


def test_overrides_are_validated_like_the_file():
    assert load_config(PAPER_CONFIG, accounting="faithful").accounting == "faithful"
    with pytest.raises(ConfigError, match="Invalid enum value"):
        load_config(PAPER_CONFIG, accounting="bogus")
    with pytest.raises(ConfigError):
        load_config(PAPER_CONFIG, colour="red")


@pytest.mark.parametrize("path, value, says", [
    (("market", "offers", 0, "price_aud_per_mwh"), float("nan"), "price_aud_per_mwh"),
    (("market", "offers", 0, "price_aud_per_mwh"), -5000.0, ">= -1000.0"),
    (("market", "offers", 0, "price_aud_per_mwh"), 1e308, "<= 100000.0"),
    (("market", "offers", 0, "power_mw"), float("inf"), "must be a finite number"),
    (("battery", "max_discharge_mw"), float("inf"), "battery.max_discharge_mw"),
    (("battery", "energy_capacity_mwh"), float("inf"), "battery.energy_capacity_mwh"),
    (("seed",), -1, "$.seed"),
])
def test_numbers_that_would_fail_later_are_refused_at_load(tmp_path, path, value, says) -> None:
    """NaN, infinities, prices beyond the floor or any cap, a negative seed: each failed
    deep inside a run (a traceback, a hang in proxsuite, a run with no bid); now the loader
    names the field."""
    raw = msgspec.yaml.decode(PAPER_CONFIG.read_bytes())
    node = raw
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(msgspec.yaml.encode(raw))
    with pytest.raises(ConfigError) as exc:
        load_config(bad)
    assert says in str(exc.value)


def test_a_start_time_with_a_zone_is_refused_with_the_reason(tmp_path) -> None:
    text = PAPER_CONFIG.read_text().replace("start: 2018-06-02T00:00:00",
                                            "start: 2018-06-02T00:00:00+10:00")
    bad = tmp_path / "tz.yaml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match="give them without a zone"):
        load_config(bad)


@pytest.mark.parametrize(("old", "new", "says"), [
    ("seed: 0", "seed: 0\nseed: 7", r"`seed` is given twice \(lines \d+ and \d+\)"),
    ("  max_charge_mw: 300", "  max_charge_mw: 300\n  max_charge_mw: 10",
     r"`battery.max_charge_mw` is given twice"),
    ("battery:", "battery:\n  energy_capacity_mwh: 5\nbattery:",
     r"`battery` is given twice \(lines \d+ and \d+\)"),
])
def test_a_key_or_section_given_twice_is_an_error_naming_both_lines(tmp_path, old, new,
                                                                    says) -> None:
    """YAML keeps the last of two keys silently: the second battery section would have
    replaced the first, unseen."""
    with pytest.raises(ConfigError, match=says):
        load_config(_with(old, new, tmp_path))


def test_the_shipped_configs_give_no_key_twice() -> None:
    from foundation.config import duplicate_keys

    for path in sorted(PAPER_CONFIG.parent.glob("*.yaml")):
        assert duplicate_keys(path.read_text()) == [], path


def test_nested_aliases_are_checked_once_not_expanded(tmp_path) -> None:
    """A document of aliases nested ten deep (a thousand million keys if expanded) is
    checked in an instant, and a key twice inside an aliased section is still named."""
    import time

    from foundation.config import duplicate_keys

    lines = ["a0: &a0 {x: 1, y: 2}"] + [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]"
                                        for i in range(1, 10)]
    started = time.perf_counter()
    assert duplicate_keys("\n".join(lines)) == []
    assert time.perf_counter() - started < 5.0
    assert duplicate_keys("s: &s {x: 1, x: 2}\nt: *s") == [
        "`s.x` is given twice (lines 1 and 1): one of them would be ignored"]


def test_price_scenarios_need_an_anchored_response_and_a_persistence_in_0_1(tmp_path) -> None:
    """Each scenario is the anchor of the response: on the paper's fixed stack there is
    nothing to anchor, so the config says so at load, not a run that ignores it."""
    with pytest.raises(ConfigError, match="needs mpc.response: anchored"):
        load_config(_with("horizon: 48", "horizon: 48\n  uncertainty: error_scenarios",
                          tmp_path))
    history = Path(__file__).parents[2] / "configs" / "history.yaml"
    cfg = load_config(history, mpc={"uncertainty": "error_scenarios"})
    assert cfg.mpc.uncertainty == "error_scenarios" and cfg.mpc.scenario_persistence == 1.0
    with pytest.raises(ConfigError, match="scenario_persistence"):
        load_config(history, mpc={"uncertainty": "error_scenarios",
                                  "scenario_persistence": 1.5})
