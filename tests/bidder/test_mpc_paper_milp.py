"""Every one of the 5,809 MPC problems of the paper run, against the exact MILP."""

from __future__ import annotations

import numpy as np
import pytest

from tests.reference.milp_mpc import solve_milp

REL_GAP = 1e-3
ABS_GAP_AUD = 1.0
CHUNKS = 4


@pytest.mark.parametrize("chunk", range(CHUNKS))
def test_every_paper_mpc_problem_within_0_1_percent_of_milp(paper_run, chunk):
    result, _ = paper_run
    problems = result.controller.problems
    assert len(problems) == result.scenario.n_intervals == 5809
    scenario = result.scenario
    gaps = []
    for p in problems[chunk::CHUNKS]:
        milp = solve_milp(scenario.config.battery, scenario.energy_hours,
                          p.price_forecast_aud_per_mwh, p.soe_mwh)
        gap = abs(p.plan.objective_aud - milp.objective_aud)
        assert gap <= max(REL_GAP * abs(milp.objective_aud), ABS_GAP_AUD), (p.interval_id, gap)
        assert p.plan.discharge_mw[0] * p.plan.charge_mw[0] == 0.0
        gaps.append(gap / max(abs(milp.objective_aud), 1.0))
    assert np.max(gaps) <= REL_GAP
