"""The command line's parser is cheap to build: every service process builds it first."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

HEAVY = ("pandas", "scipy", "torch", "proxsuite", "piqp", "zenoh", "rerun", "sklearn",
         "matplotlib")
"""What a process imports only when its command needs it: each of these costs a service
tenths of a second of start-up (the whole set about 0.6 s warm), and a viewer or a
bidder needs few of them."""


def test_the_parser_imports_no_heavy_library():
    # A fresh interpreter: this test process has imported everything already.
    code = ("import json, sys; from pricemaker.cli import _parser; p = _parser(); "
            "p.parse_args(['bidder', '--config', 'configs/paper.yaml']); "
            "print(json.dumps(sorted(m for m in sys.modules if '.' not in m)))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True, timeout=60)
    loaded = set(json.loads(out.stdout))
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))
    # ...and the parser still offers every controller and subcommand it did.
    from bidder.registry import CONTROLLERS
    from pricemaker.cli import _parser

    helps = _parser().format_help()
    for command in ("simulate", "run", "emulator", "bidder", "trainer", "view", "heldout",
                    "sweep", "forecasts"):
        assert command in helps
    run_help = subprocess.run([sys.executable, "-m", "pricemaker.cli", "run", "--help"],
                              cwd=ROOT, capture_output=True, text=True, check=True,
                              timeout=60).stdout
    assert all(c in run_help for c in CONTROLLERS)


def test_the_usage_text_names_every_subcommand():
    import argparse

    import pricemaker.cli as cli

    parser = cli._parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    usage = cli.__doc__.split("\n\n")[1]
    listed = {line.split()[1] for line in usage.splitlines() if line.strip()}
    assert listed == set(sub.choices), (set(sub.choices) - listed, listed - set(sub.choices))


def test_simulate_help_lists_every_controller_with_its_line():
    from bidder.registry import SPECS

    out = subprocess.run([sys.executable, "-m", "pricemaker.cli", "simulate", "--help"],
                         cwd=ROOT, capture_output=True, text=True, check=True, timeout=60).stdout
    lines = out.split("controllers:\n", 1)[1].splitlines()
    assert [line.split()[0] for line in lines if line.strip()] == list(SPECS)
    assert all(spec.doc in out for spec in SPECS.values())


def test_a_sweep_setting_is_read_as_yaml_and_checked_like_the_file():
    """``sweep --set SECTION.FIELD=VALUE``: the value as YAML, into the config's overrides;
    a malformed setting, one given twice, or a value the config refuses is a one-line
    error naming it."""
    import argparse

    import pytest

    from foundation.config import ConfigError, load_config
    from pricemaker.cli.common import config_setting, settings_overrides

    got = settings_overrides([config_setting("mpc.curve_purchase_limit=0.1"),
                              config_setting("mpc.bids=curve"),
                              config_setting("value.terminal=true")])
    assert got == {"mpc": {"curve_purchase_limit": 0.1, "bids": "curve"},
                   "value": {"terminal": True}}
    cfg = load_config(ROOT / "configs" / "history.yaml", **got)
    assert (cfg.mpc.curve_purchase_limit, cfg.mpc.bids, cfg.value.terminal) == (0.1, "curve",
                                                                               True)
    for bad in ("mpc.curve_purchase_limit", "curve_purchase_limit=0.1", "mpc.=1",
                "mpc.a.b=1", "mpc.bids=[unclosed"):
        with pytest.raises(argparse.ArgumentTypeError):
            config_setting(bad)
    with pytest.raises(ConfigError, match="given twice"):
        settings_overrides([config_setting("mpc.bids=curve"), config_setting("mpc.bids=pair")])
    r = subprocess.run([sys.executable, "-m", "pricemaker.cli", "sweep", "--config",
                        "configs/history.yaml", "--set", "mpc.curve_purchase_limit=2",
                        "--out", "/nonexistent/never-written"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "curve_purchase_limit" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
