"""Exact reference for the MPC: the paper's eqs. 4-9 as a MILP with the binaries, in HiGHS.

Independent of bidder.mpc (no shared code): variables g, l, soe, m per interval, the
charge/discharge exclusion with binaries, solved to a relative MIP gap of 1e-9.
"""

from __future__ import annotations

from dataclasses import dataclass

import highspy
import numpy as np
import scipy.sparse as sp

from foundation.config import BatteryConfig


@dataclass(frozen=True)
class MilpPlan:
    objective_aud: float
    discharge_mw: np.ndarray
    charge_mw: np.ndarray
    soe_mwh: np.ndarray


def solve_milp(battery: BatteryConfig, energy_hours: float, prices: np.ndarray,
               soe0_mwh: float) -> MilpPlan:
    lam = np.asarray(prices, dtype=float)
    H = lam.size
    h = energy_hours
    b = battery
    # columns: g[0:H], l[H:2H], soe[2H:3H], m[3H:4H]
    n = 4 * H
    cost = np.zeros(n)
    cost[:H] = lam * h
    cost[H:2 * H] = -lam * h
    lower = np.zeros(n)
    upper = np.concatenate([np.full(H, b.max_discharge_mw), np.full(H, b.max_charge_mw),
                            np.full(H, b.energy_capacity_mwh), np.ones(H)])
    lower[2 * H:3 * H] = b.soe_min_mwh
    rows, rlo, rhi = [], [], []
    eye = sp.identity(H, format="csr")
    shift = sp.eye(H, k=-1, format="csr")
    zero = sp.csr_matrix((H, H))
    # soe_t - soe_{t-1} + g_t h / eta_d - l_t h eta_c = 0  (soe_{-1} = soe0)
    rows.append(sp.hstack([eye * (h / b.discharge_efficiency), -eye * (h * b.charge_efficiency),
                           eye - shift, zero]))
    rhs = np.zeros(H)
    rhs[0] = soe0_mwh
    rlo.append(rhs)
    rhi.append(rhs)
    # l_t <= P_l m_t ; g_t <= P_g (1 - m_t)
    rows.append(sp.hstack([zero, eye, zero, -eye * b.max_charge_mw]))
    rlo.append(np.full(H, -np.inf))
    rhi.append(np.zeros(H))
    rows.append(sp.hstack([eye, zero, zero, eye * b.max_discharge_mw]))
    rlo.append(np.full(H, -np.inf))
    rhi.append(np.full(H, b.max_discharge_mw))
    A = sp.vstack(rows).tocsc()

    lp = highspy.HighsLp()
    lp.num_col_ = n
    lp.num_row_ = A.shape[0]
    lp.col_cost_ = cost
    lp.col_lower_ = lower
    lp.col_upper_ = upper
    lp.row_lower_ = np.concatenate(rlo)
    lp.row_upper_ = np.concatenate(rhi)
    lp.sense_ = highspy.ObjSense.kMaximize
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = A.indptr
    lp.a_matrix_.index_ = A.indices
    lp.a_matrix_.value_ = A.data
    lp.integrality_ = [highspy.HighsVarType.kContinuous] * (3 * H) + \
        [highspy.HighsVarType.kInteger] * H
    solver = highspy.Highs()
    solver.setOptionValue("output_flag", False)
    solver.setOptionValue("mip_rel_gap", 1e-9)
    solver.setOptionValue("mip_abs_gap", 1e-9)
    solver.setOptionValue("threads", 1)
    solver.passModel(lp)
    solver.run()
    status = solver.getModelStatus()
    if status != highspy.HighsModelStatus.kOptimal:
        raise RuntimeError(f"HiGHS: {solver.modelStatusToString(status)}")
    x = np.array(solver.getSolution().col_value)
    return MilpPlan(objective_aud=float(solver.getInfo().objective_function_value),
                    discharge_mw=x[:H], charge_mw=x[H:2 * H], soe_mwh=x[2 * H:3 * H])
