"""The simulated plant against closed forms and the properties it must hold."""

import dataclasses
import math

import numpy as np
import pytest
import scipy.signal
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from traction.model import grasp_ratio, paper_state_space
from traction.plant import Command, Departures, Flags, SimulatedPlant, preset
from traction.plant.sim.settings import DriverSettings, TissueSettings
from traction.settings import override


def paper_plant(**overrides):
    s = preset("bench_ideal").paper_model()
    return SimulatedPlant(override(s, overrides) if overrides else s, seed=3)


def test_paper_model_plant_equals_closed_form_state_space():
    """All departures off: the plant is x' = Bu, y = Cx + Du, checked by exact ZOH."""
    plant = paper_plant()
    params = plant.settings.forceps  # paper_model() sets its k_t, c_t to the truth's
    tis = plant.settings.tissue
    assert (params.kt_N_per_mm, params.ct_N_s_per_mm) == (tis.k0_N_per_mm, tis.ct_N_s_per_mm)
    lin = paper_state_space(params)
    disc = lin.discretize(plant.period_s)
    rng = np.random.default_rng(0)
    x = np.zeros(2)
    t = np.arange(400) * plant.period_s
    U = np.column_stack([1.5 * np.sin(2 * np.pi * 0.4 * t), 0.8 * np.cos(2 * np.pi * 0.3 * t)])
    U += 0.2 * rng.standard_normal(U.shape)
    for u in U:
        plant.write(Command(*u))
        x = disc.A @ x + disc.B @ u
        y = lin.C @ x + lin.D @ u  # the damper sees the velocity over the last period
        tr = plant.truth()
        np.testing.assert_allclose([tr.dp_mm, tr.dl_mm], x, atol=1e-10)
        np.testing.assert_allclose([tr.Fg_N, tr.Fp_N], y, atol=1e-10)
        assert tr.ts_mm == pytest.approx(tr.du_mm, abs=1e-12)  # t_s = d_u exactly
        m = plant.read()
        assert m.Fd_N == pytest.approx(tr.Fd_N, abs=1e-12)  # no sensor imperfections


def test_driver_lag_matches_the_closed_form_of_a_filtered_command():
    """d = integral of the lag-filtered command; compared with scipy's ZOH simulation of
    1/(s (tau s + 1)) for a piecewise-constant command."""
    s = preset("bench_ideal")
    lower = DriverSettings(tau_s=0.05, a_max_mm_s2=math.inf)
    s = dataclasses.replace(s, lower=lower, upper=lower)
    plant = SimulatedPlant(s, seed=0)
    n = 300
    u = np.where(np.arange(n) < 100, 4.0, np.where(np.arange(n) < 200, -2.0, 1.0))
    pos = []
    for v in u:
        plant.write(Command(v, 0.5 * v))
        tr = plant.truth()
        pos.append((tr.dl_mm, tr.du_mm))
    pos = np.array(pos)
    tau = lower.tau_s  # position d, velocity v: d' = v, v' = (u - v) / tau
    ss = (
        np.array([[0.0, 1.0], [0.0, -1 / tau]]),
        np.array([[0.0], [1 / tau]]),
        np.array([[1.0, 0.0]]),
        np.zeros((1, 1)),
    )
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete(ss, s.period_s, "zoh")
    _, y, _ = scipy.signal.dlsim((Ad, Bd, Cd, Dd, s.period_s), np.append(u, 0.0))
    y = y.ravel()[1:]  # dlsim's y[k] is before u[k] acts; the plant reports after
    np.testing.assert_allclose(pos[:, 0], y, atol=1e-9)
    np.testing.assert_allclose(pos[:, 1], 0.5 * y, atol=1e-9)


commands = st.lists(
    st.tuples(st.floats(-40, 40), st.floats(-40, 40), st.integers(1, 40)), min_size=1, max_size=8
)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(commands)
def test_speed_acceleration_and_travel_limits_hold_at_every_internal_step(segments):
    s = preset("bench_ideal")
    s = dataclasses.replace(
        s,
        lower=DriverSettings(v_max_mm_s=10.0, a_max_mm_s2=200.0, travel_min_mm=-3, travel_max_mm=4),
        upper=DriverSettings(v_max_mm_s=6.0, a_max_mm_s2=150.0, travel_min_mm=-2, travel_max_mm=2),
    )
    plant = SimulatedPlant(s, seed=1, record_internal=True)
    h = s.internal_step_s
    over = False
    for u1, u2, k in segments:
        for _ in range(k):
            plant.write(Command(u1, u2))
            m = plant.read()
            clipped = abs(u1) > 10.0 or abs(u2) > 6.0
            over |= clipped
            assert bool(m.flags & Flags.COMMAND_CLIPPED) == clipped
            assert abs(m.u1_applied_mm_s) <= 10.0 and abs(m.u2_applied_mm_s) <= 6.0
    arr = np.array(plant.internal)
    for col, drv in ((1, s.lower), (2, s.upper)):
        x, v = arr[:, col], arr[:, col + 2]
        assert np.all(x >= drv.travel_min_mm) and np.all(x <= drv.travel_max_mm)
        assert np.all(np.abs(v) <= drv.v_max_mm_s + 1e-12)
        dv = np.diff(np.concatenate([[0.0], v]))
        # stopping at a travel end is an impact, not a driven acceleration
        at_end = (x[:] == drv.travel_min_mm) | (x[:] == drv.travel_max_mm)
        assert np.all(np.abs(dv[~at_end]) <= drv.a_max_mm_s2 * h + 1e-9)
    kinds = [e.kind for e in plant.pop_events()]
    assert ("command_clipped" in kinds) == over


def test_bad_command_stops_the_drivers_and_is_logged():
    plant = SimulatedPlant("bench_ideal", seed=0)
    plant.write(Command(2.0, 1.0))
    plant.write(Command(math.nan, 1.0))
    m = plant.read()
    assert m.flags & Flags.BAD_COMMAND
    assert m.u1_applied_mm_s == 0.0 and m.u2_applied_mm_s == 0.0
    assert [e.kind for e in plant.pop_events()] == ["bad_command"]


def test_camera_delivers_30_hz_frames_with_the_configured_latency():
    s = override(preset("bench_ideal"), {"camera": {"latency_s": 0.07, "drop_prob": 0.0}})
    plant = SimulatedPlant(s, seed=5)
    frames = {}
    for _ in range(600):
        plant.write(Command(0.5, 0.2))
        m = plant.read()
        age = m.time_s - m.cam_time_s
        assert 0.07 - 1e-9 <= age < 0.07 + 1 / 30 + 1e-9
        frames[m.cam_frame_id] = m.cam_time_s
    ids = sorted(frames)
    assert ids == list(range(ids[0], ids[-1] + 1))  # no gaps without drops
    np.testing.assert_allclose(np.diff([frames[i] for i in ids]), 1 / 30, atol=1e-12)
    # a frame shows t_s as it was when captured, not when delivered (within the noise)
    s2 = override(s, {"departures": {"sensor_imperfections": True}, "camera": {"noise_mm": 0.0}})
    p2 = SimulatedPlant(s2, seed=5, record_internal=True)
    for _ in range(300):
        p2.write(Command(0.0, 1.0))
    m = p2.read()
    hist = np.array(p2.internal)
    assert m.ts_mm == pytest.approx(np.interp(m.cam_time_s, hist[:, 0], hist[:, 5]), abs=1e-9)


def test_dropped_frames_are_never_delivered():
    s = override(preset("bench_ideal"), {"camera": {"drop_prob": 0.5}})
    plant = SimulatedPlant(s, seed=2)
    seen = set()
    for _ in range(900):
        plant.write(Command.hold())
        seen.add(plant.read().cam_frame_id)
    assert 0.3 < len(seen) / 270 < 0.7  # 9 s at 30 Hz, about half dropped


def run_trace(seed, n=300):
    plant = SimulatedPlant("chicken", seed=seed)
    out = []
    for k in range(n):
        plant.write(Command(0.5 * math.sin(k / 30), 0.3))
        m = plant.read()
        out.append((m.Fd_N, m.ts_mm, m.dl_mm, m.du_mm, m.cam_frame_id))
    return np.array(out)


def test_same_seed_same_run_bit_for_bit_and_different_seed_differs():
    a, b, c = run_trace(7), run_trace(7), run_trace(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_coupling_identity_holds_along_a_run():
    """F_g = (F_p + F_s) G in the truth (jaw return force aside) with other departures on."""
    s = override(preset("bench_ideal"), {"departures": {"jaw_travel": False}})
    plant = SimulatedPlant(s, seed=4)
    G = grasp_ratio(s.forceps)
    for k in range(500):
        plant.write(Command(1.0 if k > 200 else -0.2, 0.3 if k < 250 else -0.1))
        tr = plant.truth()
        assert tr.Fg_N == pytest.approx(G * (tr.Fp_N + tr.Fs_N), rel=1e-12, abs=1e-12)


def test_jaw_travel_comes_before_contact():
    s = preset("bench_ideal")
    plant = SimulatedPlant(s, seed=0)
    gap = s.departures.jaw_travel_mm
    while plant.truth().du_mm < 0.9 * gap:
        plant.write(Command(0.0, 0.5))
        assert plant.truth().Fg_N == 0.0 and not plant.truth().contact
    for _ in range(200):
        plant.write(Command(0.0, 0.5))
    tr = plant.truth()
    assert tr.contact and tr.Fg_N > 0
    assert 0 < tr.ts_mm < tr.du_mm - gap  # series compliance takes the rest


def tissue_plant(**tissue):
    s = preset("bench_ideal")
    s = dataclasses.replace(
        s, tissue=dataclasses.replace(s.tissue, **tissue), departures=Departures.none()
    )
    return SimulatedPlant(s, seed=0, record_internal=True)


def drive(plant, u, periods):
    for _ in range(periods):
        plant.write(Command(*u))
    return [e for e in plant.pop_events() if e.kind in ("slip", "break", "split")]


def check_fires_exactly_at(plant, events, kind, exceeds):
    """Every internal step before the event stays within the limit; the event's step is
    the first beyond it. ``exceeds(Fp, Fg)`` says whether a step is beyond the limit."""
    arr = np.array(plant.internal)
    beyond = np.array([exceeds(fp, fg) for fp, fg in arr[:, 6:8]])
    assert [e.kind for e in events] == [kind]
    k = int(np.argmin(np.abs(arr[:, 0] - events[0].time_s)))
    assert beyond[k] and not beyond[:k].any()


@pytest.mark.parametrize("limit", [0.5, 1.3])
def test_split_fires_at_its_threshold_and_not_below(limit):
    plant = tissue_plant(split_Fp_N=limit)
    k = plant.settings.tissue.k0_N_per_mm  # linear here: departures are off
    # a slow pull (F_p grows 0.5 mN a period): the last period before the event ends within
    # 0.01 N of the limit
    v = 0.2
    assert drive(plant, (v, 0.0), round(0.98 * limit / k / v / 0.01)) == []
    assert plant.truth().tissue_state == "intact"
    events = drive(plant, (v, 0.0), round(0.04 * limit / k / v / 0.01))
    check_fires_exactly_at(plant, events, "split", lambda fp, fg: fp > limit)
    tr = plant.truth()
    assert tr.tissue_state == "split" and tr.Fp_N < 0.5 * limit  # stiffness fell


def test_break_fires_at_its_threshold_and_not_below():
    plant = tissue_plant(break_Fg_N=0.3)
    events = drive(plant, (-0.5, 0.5), 600)  # squeeze with the jaws held still
    check_fires_exactly_at(plant, events, "break", lambda fp, fg: fg > 0.3)
    tr = plant.truth()
    assert tr.tissue_state == "broken" and tr.Fg_N == 0.0 and tr.Fp_N == 0.0


def test_slip_fires_at_a_grip_limit_that_grows_with_grasp_force():
    F0, mu = 0.2, 3.0
    loose = tissue_plant(slip_F0_N=F0, slip_mu=mu)
    loose_events = drive(loose, (0.5, 0.0), 600)
    check_fires_exactly_at(loose, loose_events, "slip", lambda fp, fg: fp > F0 + mu * fg)
    assert loose.truth().tissue_state == "slipped" and loose.truth().Fp_N == 0.0
    held = tissue_plant(slip_F0_N=F0, slip_mu=mu)
    assert drive(held, (-0.5, 0.5), 100) == []  # grasp first: F_g rises, d_p stays 0
    held_events = drive(held, (0.6, 0.0), 1500)
    check_fires_exactly_at(held, held_events, "slip", lambda fp, fg: fp > F0 + mu * fg)

    def Fp_at(plant, event):
        arr = np.array(plant.internal)
        return arr[np.abs(arr[:, 0] - event.time_s).argmin(), 6]

    assert Fp_at(held, held_events[0]) > Fp_at(loose, loose_events[0]) + 0.3


def test_presets_differ_as_documented():
    bench, chicken, beef = (preset(n) for n in ("bench", "chicken", "beef"))
    assert math.isinf(bench.tissue.slip_F0_N) and math.isinf(bench.tissue.split_Fp_N)
    assert bench.reference.enabled and not chicken.reference.enabled
    for a, b in ((chicken.tissue, beef.tissue),):
        assert b.k0_N_per_mm > a.k0_N_per_mm
        assert b.split_Fp_N > a.split_Fp_N and b.break_Fg_N > a.break_Fg_N
    assert isinstance(chicken.tissue, TissueSettings)


def test_reference_pressure_sensor_saturates_and_flags():
    plant = SimulatedPlant("bench_ideal", seed=0)
    for _ in range(400):
        plant.write(Command(-2.0, 2.0))
    m, tr = plant.read(), plant.truth()
    assert tr.Fg_N > 0.6
    assert m.Fg_ref_N == 0.6 and m.flags & Flags.FG_REF_SATURATED
