"""The MPC: optimality against a second solver, limits, soft limits, fallback, offset-free."""

import casadi as ca
import numpy as np
import pytest

from tests import factories
from tests.mpc.condensed import CondensedQP, prediction
from traction.control import ModeSchedule
from traction.estimation import CompensatedEstimator
from traction.model import ModelParams, grasp_ratio
from traction.mpc import MPC, STATUS_OK, STATUS_SOLVER_FALLBACK, MPCSettings
from traction.mpc.controller import STATUS_RESOLVED
from traction.plant import SimulatedPlant, preset
from traction.reference import PiecewiseLinear, step, traction_profile
from traction.run.loop import run_closed_loop
from traction.settings import SettingsError, override


def estimate(x0, y, healthy=True):
    return factories.estimate(
        Fg_N=y[0], Fp_N=y[1], dp_mm=x0[0], ds_mm=x0[1], ts_mm=x0[0] - x0[1], healthy=healthy
    )


def active_set_solution(mpc: MPC, plugin: str) -> np.ndarray:
    """The same QP in the *condensed* form, solved by an active-set method through CasADi."""
    last = mpc.last_qp
    Ad, Bd, C, D = last["model"]
    N = mpc.settings.horizon
    cq = CondensedQP(N, mpc.G, nx=Ad.shape[0])
    pred = prediction(Ad, Bd, C, D, N)
    P, A = cq.matrices(pred, last["weights"])
    q, lo, hi, _ = cq.vectors(
        pred,
        last["weights"],
        mpc.limits,
        last["y_hat"],
        last["x0"],
        last["u_prev"],
        last["refs"],
        D,
        last["u_bounds"],
        last["dp_origins"],
    )
    H = P.toarray()
    H = H + np.triu(H, 1).T
    Ad_ = A.toarray()
    opts = {
        "qrqp": {"print_iter": False, "print_header": False, "print_info": False, "max_iter": 5000},
        "qpoases": {"printLevel": "none", "nWSR": 100000, "error_on_fail": True, "verbose": False},
    }[plugin]
    solver = ca.conic("qp", plugin, {"h": ca.DM(H).sparsity(), "a": ca.DM(Ad_).sparsity()}, opts)
    big = 1e20
    sol = solver(h=H, g=q, a=Ad_, lba=np.maximum(lo, -big), uba=np.minimum(hi, big))
    assert solver.stats()["success"]
    return np.array(sol["x"]).ravel()[: 2 * N]


@pytest.mark.parametrize("case", range(40))
def test_osqp_optimum_matches_an_independent_active_set_solve(case):
    """Random parameters, physically consistent states (forces from the model at the state
    plus a disturbance), random references (some beyond the limits), every mode: OSQP on the
    sparse form and qpOASES on the condensed form find the same inputs."""
    rng = np.random.default_rng(100 + case)
    params = ModelParams(
        theta_deg=rng.uniform(10, 50),
        kt_N_per_mm=rng.uniform(0.05, 1.0),
        ct_N_s_per_mm=rng.uniform(0.001, 0.05),
        ks_N_per_mm=rng.uniform(1, 5),
    )
    mode = ["joint", "grasp", "pull"][case % 3]
    N = [5, 10, 20][case % 3]
    s = MPCSettings(
        horizon=N,
        eps_abs=1e-8,
        eps_rel=1e-8,
        max_iter=400000,
        Fg_max_N=rng.uniform(0.3, 1.0),
        Fp_max_N=rng.uniform(1.5, 3.0),
    )
    mpc = MPC(params, s, ModeSchedule.constant(mode))
    mpc.u_prev = np.clip(rng.uniform(-1, 1, 2) * s.du_max * 3, -s.u_max, s.u_max)
    Fp, Fs = rng.uniform(-0.2, 1.4), rng.uniform(0.3, 4.5)
    dp = Fp / params.kt_N_per_mm
    x0 = np.array([dp, dp - Fs / params.ks_N_per_mm])
    y = np.array([grasp_ratio(params) * (Fp + Fs), Fp]) + rng.uniform(-0.05, 0.05, 2)
    t0 = rng.uniform(0, 10)
    times = (0.0, t0, t0 + 0.5, 40.0)
    ref = PiecewiseLinear(
        times,
        tuple(rng.uniform(0, 1.1 * s.Fg_max_N, 4)),
        tuple(rng.uniform(-0.5, 1.1 * s.Fp_max_N, 4)),
    )
    cmd = mpc(t0, estimate(x0, y), ref)
    # its own answer: as OSQP gave it, or re-solved after the check (a failed polish)
    assert mpc.status in (STATUS_OK, STATUS_RESOLVED), mpc.status_text
    U = mpc.solution[: 2 * N]
    np.testing.assert_allclose(U, active_set_solution(mpc, "qpoases"), atol=1e-4)
    # every hard constraint holds
    u_prev = mpc.last_qp["u_prev"]
    Uk = U.reshape(N, 2)
    assert np.all(np.abs(Uk) <= mpc.last_qp["u_bounds"] + 1e-6)
    moves = np.diff(np.vstack([u_prev, Uk]), axis=0)
    assert np.all(np.abs(moves) <= s.du_max + 1e-6)
    assert abs(cmd.u1_mm_s - U[0]) < 1e-5 and abs(cmd.u2_mm_s - U[1]) < 1e-5


def test_default_limits_agree_with_the_simulated_drivers():
    plant, s = preset("bench_ideal"), MPCSettings()
    assert s.v1_max_mm_s <= plant.lower.v_max_mm_s and s.v2_max_mm_s <= plant.upper.v_max_mm_s
    assert s.a1_max_mm_s2 <= plant.lower.a_max_mm_s2
    assert s.a2_max_mm_s2 <= plant.upper.a_max_mm_s2
    with pytest.raises(SettingsError, match="horizon"):
        MPCSettings(horizon=0)


def run(
    ref, duration, settings=None, plant_settings=None, schedule=None, model=None, seed=2, **attrs
):
    ps = plant_settings or preset("bench_ideal")
    mpc = MPC(model or ps.forceps, settings or MPCSettings(), schedule)
    for k, v in attrs.items():  # e.g. resolver: the re-solve, replaced
        setattr(mpc, k, v)
    plant = SimulatedPlant(ps, seed=seed)
    log = run_closed_loop(plant, CompensatedEstimator(ps.forceps), mpc, ref, duration, seed=seed)
    return log, mpc


def check_hard_limits(log, s: MPCSettings):
    u = np.column_stack([log["u1_mm_s"], log["u2_mm_s"]])
    assert np.all(np.abs(u) <= s.u_max + 1e-9)
    moves = np.abs(np.diff(np.vstack([[0.0, 0.0], u]), axis=0))
    assert np.all(moves <= s.du_max + 1e-9)
    assert not log.events_of("command_clipped")  # the plant never had to clip


def test_step_is_tracked_without_overshoot_beyond_the_soft_limit():
    s = MPCSettings(Fg_max_N=0.3)
    log, _ = run(step("Fg", 0.3, at_s=0.5, duration_s=4.0), 4.0, s)
    check_hard_limits(log, s)
    assert log["Fg_true_N"].max() <= 0.3 + 0.002  # the gauge's noise is 0.0003 N on F_g
    assert abs(np.median(log["Fg_true_N"][log["t_s"] > 3.0]) - 0.3) < 0.003


def test_an_infeasible_request_is_met_at_the_limit_not_beyond():
    s = MPCSettings(Fg_max_N=0.25)
    log, mpc = run(step("Fg", 0.35, at_s=0.5, duration_s=4.0), 4.0, s)
    check_hard_limits(log, s)
    late = log["t_s"] > 3.0
    assert log["Fg_true_N"].max() <= 0.25 + 0.002
    assert abs(np.median(log["Fg_true_N"][late]) - 0.25) < 0.003
    assert log.events_of("reference_limited")


def test_an_osqp_failure_is_solved_again_by_clarabel_not_a_fallback():
    """OSQP stopped at its iteration limit: the step is the interior-point answer (status 3),
    the same first moves as OSQP's own answer when it is allowed to converge."""
    mpc = MPC(preset("bench_ideal").forceps, MPCSettings(max_iter=1))
    ref_mpc = MPC(preset("bench_ideal").forceps)
    est = estimate([0.0, 0.0], [0.05, 0.02])
    cmd, want = mpc(0.5, est, traction_profile()), ref_mpc(0.5, est, traction_profile())
    assert mpc.status == STATUS_RESOLVED and ref_mpc.status == STATUS_OK
    assert mpc.resolves == 1  # not a fallback: no fallback event
    assert [e.kind for e in mpc.pop_events()] == ["mpc_contact"]
    assert (cmd.u1_mm_s, cmd.u2_mm_s) == pytest.approx((want.u1_mm_s, want.u2_mm_s), abs=1e-4)


def _failing(*_args):
    return None, "injected failure"


def test_solver_failure_falls_back_to_holding_still_within_limits():
    # both solvers fail: OSQP at its iteration limit, Clarabel (its re-solve) as well
    s = MPCSettings(max_iter=1)
    log, mpc = run(traction_profile(), 2.0, s, resolver=_failing)
    assert np.all(log["ctrl_status"] == STATUS_SOLVER_FALLBACK)
    assert log.events_of("mpc_fallback")
    assert np.all(log["u1_mm_s"] == 0.0) and np.all(log["u2_mm_s"] == 0.0)
    # from motion, the fallback decelerates at the move limit: never a jump beyond it
    mpc = MPC(preset("bench_ideal").forceps, MPCSettings(max_iter=1))
    mpc.resolver = _failing
    mpc.u_prev = np.array([10.0, -3.0])
    cmd = mpc(0.0, estimate([0.0, 0.0], [0.1, 0.1]), traction_profile())
    assert cmd.u1_mm_s == pytest.approx(10.0 - 4.0) and cmd.u2_mm_s == pytest.approx(0.0)
    assert mpc.status == STATUS_SOLVER_FALLBACK


def test_unhealthy_estimate_is_a_flagged_fallback():
    mpc = MPC(preset("bench_ideal").forceps)
    cmd = mpc(0.0, estimate([0.0, 0.0], [0.0, 0.0], healthy=False), traction_profile())
    assert (cmd.u1_mm_s, cmd.u2_mm_s) == (0.0, 0.0) and mpc.status != STATUS_OK
    assert [e.kind for e in mpc.pop_events()] == ["mpc_fallback"]


@pytest.mark.parametrize("factor", [0.5, 1.5])
def test_offset_free_under_wrong_tissue_parameters(factor):
    ps = preset("bench_ideal").paper_model()  # noise-free, Kelvin-Voigt truth
    wrong = ps.forceps.with_(
        kt_N_per_mm=factor * ps.forceps.kt_N_per_mm, ct_N_s_per_mm=factor * ps.forceps.ct_N_s_per_mm
    )
    ref = PiecewiseLinear((0.0, 2.0, 4.0, 10.0), (0.0, 0.2, 0.2, 0.2), (0.0, 0.0, 1.0, 1.0))
    # (the issue-13 move weights converge more slowly than the first round's: 10 s, not 8)
    log, _ = run(ref, 10.0, plant_settings=ps, model=wrong)
    late = log["t_s"] > 9.0
    assert np.abs(log["Fg_true_N"][late] - 0.2).max() < 1e-3
    assert np.abs(log["Fp_true_N"][late] - 1.0).max() < 1e-3


def test_pull_mode_locks_the_upper_driver_and_grasp_mode_holds_the_pull():
    ref = PiecewiseLinear((0.0, 2.0, 3.0, 6.0), (0.0, 0.2, 0.2, 0.2), (0.0, 0.0, 0.0, 1.0))
    sched = ModeSchedule([(0.0, "grasp"), (3.0, "pull")])
    log, mpc = run(ref, 6.0, schedule=sched)
    t = log["t_s"]
    grasp, pull = t < 3.0, t >= 3.0
    assert np.abs(log["Fp_true_N"][grasp & (t > 1.0)]).max() < 0.03  # jaws kept still
    u2 = log["u2_mm_s"][pull]
    n_ramp = int(np.ceil(abs(log["u2_mm_s"][grasp][-1]) / MPCSettings().du_max[1]))
    assert np.all(u2[n_ramp:] == 0.0)
    assert abs(log["Fp_true_N"][-1] - 1.0) < 0.02


def test_a_nonlinear_tissue_law_plugs_in_and_is_relinearized():
    ps = preset("bench_ideal")
    tis = ps.tissue  # the bench's strain-stiffening elastic, its true parameters
    s = MPCSettings(tissue_law="strain_stiffening")
    mpc = MPC(ps.forceps, s, tissue=(tis.k0_N_per_mm, tis.b_per_mm, tis.ct_N_s_per_mm))
    ref = PiecewiseLinear(
        (0.0, 1.5, 2.0, 4.5, 6.5), (0.0, 0.2, 0.2, 0.2, 0.2), (0.0, 0.0, 0.0, 1.5, 1.5)
    )
    seen = []
    original = mpc._linearize

    def spy(x0):
        changed = original(x0)
        seen.append(mpc._model[2][1, 0])  # dF_p/dd_p of the linearization
        return changed

    mpc._linearize = spy
    log = run_closed_loop(
        SimulatedPlant(ps, seed=1), CompensatedEstimator(ps.forceps), mpc, ref, 6.5, seed=1
    )
    # the tangent stiffness follows the operating point: k0 at rest, k0 exp(b d) when pulled
    assert min(seen) == pytest.approx(tis.k0_N_per_mm, rel=0.05)
    assert max(seen) > 3 * tis.k0_N_per_mm
    late = log["t_s"] > 5.5
    assert np.abs(log["Fp_true_N"][late] - 1.5).max() < 0.02
    assert np.all(np.isin(log["ctrl_status"][log["t_s"] > 1.0], (STATUS_OK, STATUS_RESOLVED)))


def test_adaptive_mpc_updates_the_qp_data_not_its_structure():
    from traction.estimation import ObserverEstimator
    from traction.mpc.adaptive import AdaptiveMPC

    ps = override(preset("bench_ideal"), {"tissue": {"law": "kelvin_voigt", "k0_N_per_mm": 0.25}})
    wrong = ps.forceps.with_(kt_N_per_mm=0.125)  # half the truth
    ctrl = AdaptiveMPC(wrong)
    solvers = []
    original = ctrl.mpc.qp.matrices

    def spy(*a, **k):
        solvers.append(id(ctrl.mpc._solver))
        return original(*a, **k)

    ctrl.mpc.qp.matrices = spy
    ref = PiecewiseLinear(
        (0.0, 2.0, 3.0, 9.0, 12.0), (0.0, 0.2, 0.2, 0.2, 0.2), (0.0, 0.0, 0.0, 1.5, 1.5)
    )
    log = run_closed_loop(
        SimulatedPlant(ps, seed=1), ObserverEstimator(wrong), ctrl, ref, 12.0, seed=1
    )
    assert ctrl.updates >= 1 and ctrl.mpc.tissue[0] == pytest.approx(0.25, rel=0.1)
    assert len(set(solvers[1:])) == 1  # one OSQP problem, set up once; later only updated
    assert np.abs(log["Fp_true_N"][log["t_s"] > 11.5] - 1.5).max() < 0.02


def _chicken_grasp(contact_N: float):
    """The start of the traction profile on chicken (theta 10, seed 4): the run where the MPC
    pulled while the jaws were still closing and the tissue slipped at 0.196 s."""
    from traction.estimation import make_estimator
    from traction.plant import SimulatedPlant
    from traction.reference import Scaled
    from traction.registry import make_controller
    from traction.run.loop import run_closed_loop
    from traction.settings import override

    settings = override(preset("chicken"), {"forceps": {"theta_deg": 10.0}}, "plant")
    ctrl = make_controller(
        "mpc", settings.forceps, settings.period_s, plant=settings, mpc={"contact_Fg_N": contact_N}
    )
    return run_closed_loop(
        SimulatedPlant(settings, seed=4),
        make_estimator("observer", settings.forceps),
        ctrl,
        Scaled(traction_profile(), Fp_scale=0.125),
        1.5,
        seed=4,
    )


def test_the_mpc_does_not_pull_before_the_jaws_hold():
    log = _chicken_grasp(0.05)
    (contact,) = log.events_of("mpc_contact")
    assert not log.events_of("slip")
    before = log["t_s"] < contact.time_s
    assert np.all(log["u1_mm_s"][before] == 0.0)  # the lower driver held while they close
    assert np.any(log["u1_mm_s"][~before] != 0.0)  # and free once they hold
    # without the gate (the first round's MPC) the same run loses the tissue
    assert _chicken_grasp(0.0).events_of("slip")


def test_a_pull_asked_without_contact_is_said_not_silently_held():
    # F_g* 0.04 N stays below the contact level: the gate holds the pull, and says so once
    ref = PiecewiseLinear((0.0, 1.0, 3.0), (0.0, 0.04, 0.04), (0.0, 0.0, 0.5))
    log, mpc = run(ref, 3.0)
    assert not mpc.contact
    (said,) = log.events_of("mpc_no_contact")
    assert 1.0 <= said.time_s < 1.1 and np.all(log["u1_mm_s"] == 0.0)
