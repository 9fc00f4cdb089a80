"""Price-taker MPC supervisor: the paper's eqs. 4-9, solved as proxsuite QPs.

Over a horizon of H intervals, with forecast prices lambda_t, plan discharge g_t >= 0 and
charge l_t >= 0 (MW) to

    maximise   sum_t lambda_t (g_t - l_t) h                           (4)
    subject to soe_t = soe_{t-1} - g_t h / eta_d + l_t h eta_c         (5)
               m_t in {0, 1}, l_t <= m_t P_l, g_t <= (1 - m_t) P_g     (6-8)
               soe_min <= soe_t <= soe_max                             (9)

where h is the energy hours of one interval (the interval length). The binaries m_t are
handled so: the mode of the first interval (the only one applied) is
fixed by one QP per mode (discharge-first: l_0 = 0; charge-first: g_0 = 0) and the
better plan is kept; later intervals are relaxed (0 <= g_t <= P_g, 0 <= l_t <= P_l).

Both mode QPs are restrictions of the *relaxed* QP (no constraint on the first mode), so
when the relaxed optimum's first step is already single-mode it *is* the better of the
two, and they need not be solved: one QP per interval instead of two, same answer (a
test checks it against solving both). With both efficiencies equal to 1 the problem is
written with net power u_t = g_t - l_t (exact: simultaneous charge and discharge then
changes neither revenue nor energy), which halves its size.

Each QP is scaled (power / max power, energy / energy range, price / max |price| of the
window) and made strictly convex by a small quadratic term (``MPCConfig.regularization``).
Two solvers (``MPCConfig.solver``) take the same QP:

``piqp`` (the five-minute configs): PIQP's sparse interior-point method on the banded
form, the states of energy kept as variables joined by one equality per step
(e_t = e_{t-1} - g_t h / eta_d + l_t h eta_c), so its KKT system is banded and each
iteration costs O(H), against O(H^3) for the dense form (``docs/benchmarks.md`` has
both measured). It is
not warm-started, so each plan is a function of its inputs alone (a resumed run plans
as the uninterrupted one did).

``proxsuite`` (the default; the paper's runs): the condensed form (states of energy
eliminated, a dense lower-triangular constraint matrix; O(H^3) per factorisation, fine at
H = 48). A proxsuite dense problem object is built once per (form, mode) and
warm-started every interval from its previous solution shifted by one step. proxsuite's defaults suit these
LP-like QPs badly: with ``rho`` = 1e-6 it reports "solved" on wrong answers. ``rho`` =
1e-4 with ``mu_in`` = 1 is correct (within 1e-5 of the MILP on the paper run) and takes
~10 iterations per interval in the closed loop, against ~18 for ``rho`` = 1e-3 with
``mu_in`` = 0.1 (measured; see README). proxsuite's portable build is used
(:mod:`bidder._proxsuite`): its vectorised builds make the last bits of a plan depend on
heap addresses. Every problem here is feasible by
construction (idling is), so proxsuite's infeasibility detection, which misfires on
them, is switched off.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.sparse as sp

from bidder._piqp import piqp
from bidder._proxsuite import proxsuite
from foundation.battery import SOE_TOLERANCE_MWH, power_range
from foundation.config import BatteryConfig, MPCConfig

__all__ = ["MPCError", "MPCPlan", "PriceTakerMPC"]

log = logging.getLogger(__name__)

Mode = Literal["relaxed", "discharge", "charge"]

_FIRST_STEP_TOL_MW = 1e-2
"""Largest correction the first step may need to be exactly feasible (solver round-off);
anything larger is a solver failure, not noise."""
_SNAP = 1e-5
"""Scaled distance within which a planned power is snapped onto a bound or zero."""

_PIQP_EPS = 1e-9
"""PIQP's residual and duality-gap tolerance (scaled units). Where prices are flat many
plans earn the same and only the small regularization picks one; an interior point
approaches it slowly, so its tolerance is tighter than proxsuite's: at 1e-9 a plan's
powers are within 0.05 % of the maximum power of that choice (1e-6 left 2 %), for about
two more iterations."""


class MPCError(RuntimeError):
    """The supervisor could not produce a trustworthy plan."""


@dataclass(frozen=True)
class MPCPlan:
    """A plan over the horizon; only its first step becomes the bid."""

    discharge_mw: np.ndarray
    charge_mw: np.ndarray
    soe_mwh: np.ndarray
    """Planned state of energy after each interval."""
    objective_aud: float
    """Planned revenue under the forecast: sum lambda_t (g_t - l_t) h."""
    first_power_mw: float
    """The first step, made exactly feasible: + discharge, - charge."""
    mode: Literal["discharge", "charge", "idle"]
    qp_solves: int
    iterations: int


@dataclass
class _Problem:
    qp: object
    x: np.ndarray | None = None
    z: np.ndarray | None = None


@dataclass
class _Form:
    """The matrices of one horizon length (built once)."""

    horizon: int
    net: bool
    n: int
    C: np.ndarray
    H: np.ndarray
    A_banded: sp.csc_matrix
    """The banded form's equalities (piqp): e_t - e_{t-1} - k . x_t = 0 over [x, e]."""
    problems: dict[str, _Problem] = field(default_factory=dict)


class PriceTakerMPC:
    """The supervisor. :meth:`plan` is pure given its inputs (warm starts change only speed)."""

    def __init__(self, battery: BatteryConfig, energy_hours: float, config: MPCConfig, *,
                 modes: Literal["relaxed_first", "both"] = "relaxed_first"):
        """``modes="both"`` always solves the two mode QPs (the reference the shortcut is
        tested against); ``"relaxed_first"`` solves them only when the relaxed first step
        mixes charge and discharge."""
        if not energy_hours > 0:
            raise ValueError(f"energy_hours must be > 0, got {energy_hours}")
        self.battery = battery
        self.energy_hours = energy_hours
        self.config = config
        self.modes = modes
        self.p_scale = max(battery.max_discharge_mw, battery.max_charge_mw)
        self.e_range = battery.energy_capacity_mwh - battery.soe_min_mwh
        self.net = battery.charge_efficiency == 1.0 and battery.discharge_efficiency == 1.0
        self._forms: dict[int, _Form] = {}

    # ------------------------------------------------------------------ build
    def _form(self, horizon: int) -> _Form:
        form = self._forms.get(horizon)
        if form is not None:
            return form
        b = self.battery
        a = self.p_scale * self.energy_hours / self.e_range  # scaled energy per scaled power
        lower = np.tril(np.ones((horizon, horizon)))
        if self.net:
            step = np.array([-a])  # scaled energy per scaled power, per variable block
        else:
            step = np.array([-a / b.discharge_efficiency, a * b.charge_efficiency])
        soe_rows = np.hstack([k * lower for k in step])
        n = soe_rows.shape[1]
        C = np.vstack([soe_rows, np.eye(n)])
        reg = np.full(n, self.config.regularization)
        A_banded = sp.hstack([*(-k * sp.eye(horizon) for k in step),
                              sp.eye(horizon) - sp.eye(horizon, k=-1)], format="csc")
        form = _Form(horizon=horizon, net=self.net, n=n, C=C, H=np.diag(reg),
                     A_banded=A_banded)
        self._forms[horizon] = form
        return form

    def _new_qp(self, form: _Form) -> object:
        dense = proxsuite.proxqp.dense
        qp = dense.QP(form.n, 0, form.C.shape[0], False, dense.HessianType.Diagonal,
                      dense.DenseBackend.PrimalDualLDLT)
        s = qp.settings
        s.eps_abs = self.config.tolerance
        s.eps_rel = 0.0
        s.max_iter = 5000
        s.default_rho = 1e-4
        s.default_mu_in = 1.0
        s.eps_primal_inf = 1e-15
        s.eps_dual_inf = 1e-15
        s.verbose = False
        s.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
        return qp

    def _power_bounds(self, form: _Form, mode: Mode) -> tuple[np.ndarray, np.ndarray]:
        h = form.horizon
        gmax = self.battery.max_discharge_mw / self.p_scale
        lmax = self.battery.max_charge_mw / self.p_scale
        if form.net:
            lb, ub = np.full(h, -lmax), np.full(h, gmax)
            if mode == "discharge":
                lb[0] = 0.0
            elif mode == "charge":
                ub[0] = 0.0
        else:
            lb = np.zeros(2 * h)
            ub = np.concatenate([np.full(h, gmax), np.full(h, lmax)])
            if mode == "discharge":
                ub[h] = 0.0
            elif mode == "charge":
                ub[0] = 0.0
        return lb, ub

    def _bounds(self, form: _Form, s0: float, mode: Mode) -> tuple[np.ndarray, np.ndarray]:
        h = form.horizon
        lb, ub = self._power_bounds(form, mode)
        lo = np.concatenate([np.full(h, -s0), lb])
        hi = np.concatenate([np.full(h, 1.0 - s0), ub])
        return lo, hi

    # ------------------------------------------------------------------ solve
    def _solve(self, form: _Form, mode: Mode, cost: np.ndarray, s0: float,
               start: tuple[np.ndarray, np.ndarray] | None,
               H: np.ndarray | None = None) -> tuple[np.ndarray, int]:
        if self.config.solver == "piqp":
            return self._solve_banded(form, mode, cost, s0, H)
        prob = form.problems.get(mode)
        lo, hi = self._bounds(form, s0, mode)
        if prob is None:
            prob = _Problem(self._new_qp(form))
            form.problems[mode] = prob
            prob.qp.init(form.H if H is None else H, cost, None, None, form.C, lo, hi)
            prob.qp.solve()
        elif H is not None:
            prob.qp.update(H=H, g=cost, l=lo, u=hi)
        else:
            prob.qp.update(g=cost, l=lo, u=hi)
            if start is None:
                start = (self._shift(prob.x, form), self._shift(prob.z, form))
            prob.qp.solve(start[0], np.zeros(0), start[1])
        res = prob.qp.results
        iters = int(res.info.iter)
        if res.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
            # A warm start that went astray: one cold start before giving up.
            prob.qp.settings.initial_guess = (
                proxsuite.proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS)
            prob.qp.solve()
            prob.qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
            res = prob.qp.results
            iters += int(res.info.iter)
            if res.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
                # Last resort, seen at battery sizes other than the paper's: proxsuite's
                # more conservative proximal settings, with more iterations.
                st = prob.qp.settings
                keep = (st.default_rho, st.default_mu_in, st.max_iter)
                st.default_rho, st.default_mu_in, st.max_iter = 1e-3, 1e-1, 50_000
                st.initial_guess = proxsuite.proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
                prob.qp.solve()
                st.default_rho, st.default_mu_in, st.max_iter = keep
                st.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
                res = prob.qp.results
                iters += int(res.info.iter)
            if res.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
                prob.x = prob.z = None
                form.problems.pop(mode, None)
                raise MPCError(f"proxsuite did not solve the {mode} QP: {res.info.status}")
        prob.x = np.array(res.x)
        prob.z = np.array(res.z)
        return prob.x, iters

    def _new_piqp(self) -> object:
        solver = piqp.SparseSolver()
        s = solver.settings
        s.eps_abs = _PIQP_EPS
        s.eps_rel = 0.0
        s.eps_duality_gap_abs = _PIQP_EPS
        s.eps_duality_gap_rel = 0.0
        s.max_iter = 250
        s.num_threads = 1
        s.verbose = False
        return solver

    def _solve_banded(self, form: _Form, mode: Mode, cost: np.ndarray, s0: float,
                      H: np.ndarray | None) -> tuple[np.ndarray, int]:
        """The banded form with PIQP: variables [x, e], e_t the scaled state of energy
        after step t, in [0, 1]; the Hessian is x's diagonal (e has none)."""
        h, n = form.horizon, form.n

        def hessian() -> sp.csc_matrix:
            # Every diagonal entry stored, zeros too, so the pattern never changes between
            # updates (PIQP's update keeps the pattern of its setup).
            diag = np.diag(form.H if H is None else H)
            m = n + h
            return sp.csc_matrix((np.concatenate([diag, np.zeros(h)]), np.arange(m),
                                  np.arange(m + 1)), shape=(m, m))

        c = np.concatenate([cost, np.zeros(h)])
        b = np.zeros(h)
        b[0] = s0
        lb, ub = self._power_bounds(form, mode)
        x_l = np.concatenate([lb, np.zeros(h)])
        x_u = np.concatenate([ub, np.ones(h)])
        prob = form.problems.get(mode)
        if prob is None:
            prob = _Problem(self._new_piqp())
            prob.qp.setup(hessian(), c, form.A_banded, b, None, None, None, x_l, x_u)
            form.problems[mode] = prob
        elif H is not None:  # the price-maker's slopes change the Hessian every plan
            prob.qp.update(P=hessian(), c=c, b=b, x_l=x_l, x_u=x_u)
        else:
            prob.qp.update(c=c, b=b, x_l=x_l, x_u=x_u)
        status = prob.qp.solve()
        iters = int(prob.qp.result.info.iter)
        if status != piqp.PIQP_SOLVED:
            form.problems.pop(mode, None)
            raise MPCError(f"PIQP did not solve the {mode} QP: {status}")
        return np.array(prob.qp.result.x[:n]), iters

    @staticmethod
    def _shift(v: np.ndarray | None, form: _Form) -> np.ndarray | None:
        # Each block of length H (powers, then constraint rows) moves one step earlier and
        # repeats its last value: the previous plan, seen from the next interval.
        if v is None:
            return None
        h = form.horizon
        blocks = v.reshape(-1, h)
        return np.concatenate([blocks[:, 1:], blocks[:, -1:]], axis=1).ravel()

    def plan(self, price_forecast_aud_per_mwh: np.ndarray, soe_mwh: float,
             slope_aud_per_mwh_per_mw: np.ndarray | None = None) -> MPCPlan:
        """Plan from ``soe_mwh`` over the forecast (its length is the horizon used).

        ``slope_aud_per_mwh_per_mw`` (price-maker, :mod:`bidder.price_maker`): the price
        of step t is taken to fall by s_t $/MWh per MW the battery sells (rise per MW it
        buys), so the revenue of step t is (lambda_t - s_t q_t) q_t h, concave in the net
        power q_t: a quadratic term on the diagonal. Without it: the price-taker."""
        lam = np.asarray(price_forecast_aud_per_mwh, dtype=float)
        b = self.battery
        if lam.ndim != 1 or lam.size == 0 or not np.all(np.isfinite(lam)):
            raise MPCError("the price forecast must be a non-empty vector of finite prices")
        tol = SOE_TOLERANCE_MWH
        if not (b.soe_min_mwh - tol <= soe_mwh <= b.energy_capacity_mwh + tol):
            raise MPCError(f"state of energy {soe_mwh} MWh outside "
                           f"[{b.soe_min_mwh}, {b.energy_capacity_mwh}]")
        form = self._form(lam.size)
        s0 = float(np.clip((soe_mwh - b.soe_min_mwh) / self.e_range, 0.0, 1.0))
        scale = float(np.max(np.abs(lam))) or 1.0
        lam_s = lam / scale
        cost = -lam_s if form.net else np.concatenate([-lam_s, lam_s])
        H = None
        slope = None
        if slope_aud_per_mwh_per_mw is not None:
            slope = np.asarray(slope_aud_per_mwh_per_mw, dtype=float)
            if slope.shape != lam.shape or not np.all(np.isfinite(slope)) or np.any(slope < 0):
                raise MPCError("the price slope must be finite, >= 0, one per forecast step")
            # s q^2 h in the scaled variables (q = x p_scale, objective / (scale p_scale h)).
            quad = 2.0 * slope * self.p_scale / scale
            if not form.net:  # s (g - l)^2 <= s (g^2 + l^2) for g, l >= 0: a concave bound
                quad = np.concatenate([quad, quad])
            H = form.H + np.diag(quad)

        h = form.horizon

        def value(v: np.ndarray) -> float:  # the scaled objective (minimised)
            return float(cost @ v + (0.5 * v @ (H - form.H) @ v if H is not None else 0.0))

        if self.modes == "both":
            x, iters, solves, start = None, 0, 0, None
        else:
            x, iters = self._solve(form, "relaxed", cost, s0, None, H)
            solves = 1
            start = (x, form.problems["relaxed"].z) if self.config.solver == "proxsuite" else None
        if x is None or (not form.net and min(x[0], x[h]) > _SNAP):
            # Relaxed first step both charges and discharges: fix each mode, keep the better.
            candidates = []
            for mode in ("discharge", "charge"):
                xm, it = self._solve(form, mode, cost, s0, start, H)
                iters += it
                solves += 1
                candidates.append(xm)
            x = min(candidates, key=value)
        plan = self._to_plan(form, x, lam, soe_mwh, solves, iters)
        if slope is not None:
            q = plan.discharge_mw - plan.charge_mw
            plan = dataclasses.replace(plan, objective_aud=float(
                np.sum((lam - slope * q) * q) * self.energy_hours))
        return plan

    # ------------------------------------------------------------------ output
    def _to_plan(self, form: _Form, x: np.ndarray, lam: np.ndarray, soe_mwh: float,
                 solves: int, iters: int) -> MPCPlan:
        b = self.battery
        h = form.horizon
        gmax = b.max_discharge_mw / self.p_scale
        lmax = b.max_charge_mw / self.p_scale
        if form.net:
            u = np.clip(x, -lmax, gmax)
            g, l = np.maximum(u, 0.0), np.maximum(-u, 0.0)
        else:
            g, l = np.clip(x[:h], 0.0, gmax), np.clip(x[h:], 0.0, lmax)
        g = np.where(g < _SNAP, 0.0, np.where(g > gmax - _SNAP, gmax, g)) * self.p_scale
        l = np.where(l < _SNAP, 0.0, np.where(l > lmax - _SNAP, lmax, l)) * self.p_scale
        e = self.energy_hours
        soe = soe_mwh + np.cumsum(l * e * b.charge_efficiency - g * e / b.discharge_efficiency)

        # First step: the bid. Net it (the relaxed first step is single-mode, or one of the
        # mode QPs fixed it) and make it exactly feasible for the plant.
        first = float(g[0] - l[0])
        max_dis, max_chg = power_range(b, soe_mwh, e)
        feasible = min(max(first, -max_chg), max_dis)
        if abs(feasible - first) > _FIRST_STEP_TOL_MW:
            raise MPCError(f"first step {first:.6f} MW needs a correction of "
                           f"{feasible - first:.6f} MW to be feasible: solver inaccuracy")
        if math.isclose(feasible, 0.0, abs_tol=1e-9):
            feasible = 0.0
        mode = "discharge" if feasible > 0 else "charge" if feasible < 0 else "idle"
        objective = float(np.sum(lam * (g - l)) * e)
        return MPCPlan(discharge_mw=g, charge_mw=l, soe_mwh=soe, objective_aud=objective,
                       first_power_mw=feasible, mode=mode, qp_solves=solves, iterations=iters)
