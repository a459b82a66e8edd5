"""The sensors' own checks at their edges, in both engines: a noisy, saturated or stuck gauge;
a camera that degrades, runs out of order, goes stale; invalid fields; the device's flags.
Each stream is built so that the quantity the rule judges has a closed form."""

import math
import os
import shutil

import pytest

from tests.supervisor.test_supervisor import HOLD, T, est, meas
from tests.supervisor.test_supervisor_hazards import live
from traction.contracts import Flags
from traction.supervisor import SupervisorSettings, make_supervisor

HAVE_CC = shutil.which(os.environ.get("CC", "cc").split()[0]) is not None
ENGINES = [
    "python",
    pytest.param("compiled", marks=pytest.mark.skipif(not HAVE_CC, reason="no C compiler")),
]


def events(engine, steps, **kw):
    """{kind: [times]} of every event over ``steps`` (Measurement, Estimate), the drivers
    holding (the device reports the hold)."""
    sup = make_supervisor(SupervisorSettings(**kw), T, engine=engine)
    out: dict[str, list[float]] = {}
    for m, e in steps:
        sup.step(m.time_s, m, e, HOLD, pulls_tissue=False)
        for ev in sup.pop_events():
            out.setdefault(ev.kind, []).append(ev.time_s)
    return out


def gauge(values, **kw):
    """A measurement a period, the gauge reading ``values``; the camera live."""
    out = []
    for k, v in enumerate(values):
        t = k * T
        m = meas(t, Fd_N=v, ts_mm=0.3 + 1e-4 * ((3 * math.floor(t * 30)) % 5), **kw)
        out.append((m, est(t)))
    return out


@pytest.mark.parametrize("engine", ENGINES)
def test_gauge_noise_is_the_rms_second_difference_over_root_six(engine):
    # a gauge alternating +-a has second differences of 4a: RMS / sqrt 6 = 4a / sqrt 6
    g = SupervisorSettings().gauge_noise_N
    a_edge = g * math.sqrt(6) / 4
    for scale, noisy in ((1.02, True), (0.98, False)):
        a = scale * a_edge
        values = [1.0 + a * (-1) ** k for k in range(60)]
        assert ("gauge_noisy" in events(engine, gauge(values))) is noisy, scale
    # the threshold is the setting's
    values = [1.0 + 0.98 * a_edge * (-1) ** k for k in range(60)]
    assert "gauge_noisy" in events(engine, gauge(values), gauge_noise_N=0.9 * g)


@pytest.mark.parametrize("engine", ENGINES)
def test_gauge_noise_is_judged_from_thirty_readings_on(engine):
    values = [1.0 + 0.5 * (-1) ** k for k in range(60)]  # far past the threshold
    got = events(engine, gauge(values))
    assert got["gauge_noisy"][0] == pytest.approx(29 * T, abs=1e-9)  # the 30th reading
    # a reading that is not a number is no reading: it neither counts nor breaks the window
    values = [math.nan if k == 10 else v for k, v in enumerate(values)]
    got = events(engine, gauge(values))
    assert got["gauge_noisy"][0] == pytest.approx(30 * T, abs=1e-9)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_noise_burst_clears_once_it_leaves_the_window(engine):
    burst = [1.0 + 0.5 * (-1) ** k for k in range(40)]
    quiet = [1.0 + 1e-4 * (k % 3) for k in range(150)]
    got = events(engine, gauge(burst + quiet))
    assert len(got["gauge_noisy"]) == 1
    # the 48 second differences of the window are quiet 48 readings into the quiet, and the
    # hold clears clear_s (0.5 s) later
    cleared = got["gauge_noisy_cleared"][0]
    assert 0.4 + 0.48 + 0.5 - 0.02 <= cleared <= 0.4 + 0.50 + 0.5 + 0.02, cleared


@pytest.mark.parametrize("engine", ENGINES)
def test_the_gauge_saturates_at_its_range_either_way_or_by_its_flag(engine):
    r = SupervisorSettings().gauge_range_N
    for v, sat in ((r, True), (-r, True), (r - 1e-6, False), (-r + 1e-6, False)):
        assert ("gauge_saturated" in events(engine, gauge([v]))) is sat, v
    assert "gauge_saturated" in events(engine, gauge([1.0], flags=int(Flags.GAUGE_SATURATED)))


@pytest.mark.parametrize("engine", ENGINES)
def test_a_stuck_gauge_needs_the_drivers_moving_faster_than_a_twentieth_mm_s(engine):
    n = SupervisorSettings().gauge_stuck_periods
    for v, stuck in ((0.05, False), (0.06, True), (-0.06, True)):
        for field in ("u1_applied_mm_s", "u2_applied_mm_s"):
            steps = [(meas(k * T, Fd_N=1.0, **{field: v}), est(k * T)) for k in range(n + 3)]
            # (the device reports a command this host never sent: the mismatch is expected)
            got = events(engine, steps, command_tol_mm_s=1.0)
            assert ("gauge_stuck" in got) is stuck, (field, v)


def frames(ids, hz=30):
    """A measurement a period, the camera's newest frame id ``ids[k]`` (captured at its
    frame time of a ``hz`` camera), its t_s live."""
    out = []
    for k in range(len(ids)):
        t = k * T
        fid = ids[k]
        m = meas(t, cam_frame_id=fid, cam_time_s=fid / hz, ts_mm=0.3 + 1e-3 * (fid % 7))
        out.append((m, est(t)))
    return out


def every_frame(n, drop_every=None, hz=30):
    """Frame ids as a ``hz`` camera delivers them over ``n`` periods, every
    ``drop_every``-th frame lost (the newest delivered one stays the newest)."""
    ids, last = [], 0
    for k in range(n):
        f = math.floor(k * T * hz)
        if drop_every is None or f % drop_every:
            last = f
        ids.append(last)
    return ids


@pytest.mark.parametrize("engine", ENGINES)
def test_a_camera_losing_more_than_its_share_of_frames_is_logged(engine):
    # every 4th frame lost: a quarter missing, past 0.15; every 10th: a tenth, within it
    assert "camera_degraded" in events(engine, frames(every_frame(300, 4)))
    assert "camera_degraded" not in events(engine, frames(every_frame(300, 10)))
    assert "camera_degraded" in events(engine, frames(every_frame(300, 10)), camera_drop_frac=0.05)
    # logged only: the drivers go on
    sup = make_supervisor(SupervisorSettings(), T, engine=engine)
    for m, e in frames(every_frame(300, 4)):
        u = sup.step(m.time_s, m, e, HOLD)
    assert sup.mode == "normal" and "camera_degraded" in sup.active and u == HOLD


@pytest.mark.parametrize("engine", ENGINES)
def test_a_frame_older_than_the_newest_is_out_of_order(engine):
    ids = every_frame(100)
    ids[60] = ids[59] - 3  # an old frame arrives late, once
    got = events(engine, frames(ids))
    assert got["camera_out_of_order"] == [pytest.approx(60 * T, abs=1e-9)]
    # a frame repeated (the same id) is not out of order
    assert "camera_out_of_order" not in events(engine, frames([5] * 50))


@pytest.mark.parametrize("engine", ENGINES)
def test_a_camera_that_is_not_a_number_is_judged_only_with_a_frame(engine):
    # t_s not a number with no frame yet (id -1) is no invalid sensor; with a frame it is
    s = meas(0.0, ts_mm=math.nan, cam_frame_id=-1)
    assert "sensor_invalid" not in events(engine, [(s, est(0.0))])
    s = meas(0.0, ts_mm=math.nan, cam_frame_id=0)
    assert "sensor_invalid" in events(engine, [(s, est(0.0))])
    # an age that is not a number is no stale camera
    s = meas(0.0, cam_time_s=math.nan)
    assert "camera_stale" not in events(engine, [(s, est(0.0))])


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("bad", [{"healthy": False}, {"Fg_N": math.nan}, {"Fp_N": math.inf}])
def test_an_estimate_unhealthy_or_without_its_forces_is_an_invalid_sensor(engine, bad):
    got = events(engine, [(meas(0.0), est(0.0, **bad))])
    assert "sensor_invalid" in got


@pytest.mark.parametrize("engine", ENGINES)
def test_the_devices_gap_flag_is_logged_in_episodes_and_its_stale_flag_holds(engine):
    steps = []
    for k in range(160):
        flags = int(Flags.SEQ_GAP) if k in (5, 10, 15, 140) else 0
        flags |= int(Flags.STALE) if k == 30 else 0
        steps.append((live(k * T, flags=flags), est(k * T)))
    sup = make_supervisor(SupervisorSettings(), T, engine=engine)
    gaps, lost, cleared = [], [], {}
    for m, e in steps:
        sup.step(m.time_s, m, e, HOLD)
        for ev in sup.pop_events():
            if ev.kind == "frame_gap":
                gaps.append(ev)
            if ev.kind == "frames_lost":
                lost.append(ev)
            if ev.kind.endswith("_cleared"):
                cleared.setdefault(ev.kind, ev.time_s)
    # logged: gaps recurring within a second are one episode, the next after a second clear
    assert [round(ev.time_s / T) for ev in gaps] == [5, 140]
    assert 1.0 <= cleared["frame_gap_cleared"] - 15 * T <= 1.0 + 1.5 * T
    # stale frames: a hold, cleared clear_s (0.5 s) after the last
    assert [round(ev.time_s / T) for ev in lost] == [30]
    assert 0.5 <= cleared["frames_lost_cleared"] - 30 * T <= 0.5 + 1.5 * T
    assert sup.mode == "normal" and "frame_gap" in sup.active
