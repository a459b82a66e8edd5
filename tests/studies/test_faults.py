"""The fault campaign at a short duration: every fault detected, limits held, safe ends."""

import json

import pytest

from traction.studies import run_study
from traction.studies.faults import SCENARIOS

KEYS = {
    "scenario",
    "controller",
    "detected",
    "detect_latency_s",
    "reaction",
    "Fg_peak_N",
    "Fp_peak_N",
    "Fg_max_N",
    "Fp_max_N",
    "limits_held",
    "safe_end",
    "outcome",
    "host_overruns",
    "late_frames",
    "frames_lost",
}


# the link's scenarios run over a pty against the emulator on the wall clock: alone
# (tests/conftest.py); the simulated ones beside other tests
HALVES = [
    pytest.param("simulated", id="simulated"),
    pytest.param("link", id="link", marks=pytest.mark.exclusive),
]


@pytest.mark.parametrize("half", HALVES)
@pytest.mark.parametrize("controller", ["pid", "mpc"])
@pytest.mark.usefixtures("generated_mpc")  # the campaign checks the supervisor, not the solver
def test_every_scenario_is_detected_held_and_ends_safely(controller, half, tmp_path):
    expected = [
        n
        for n, sc in SCENARIOS.items()
        if (sc.controllers is None or controller in sc.controllers)
        and sc.link == (half == "link")
        and sc.short  # the gauge drifts: tests/drift/, at the traction profile's length
    ]
    s = run_study(
        "faults", controller, tmp_path, workers=2, progress=False, short=True, scenarios=expected
    )
    rows = s["scenarios"]
    assert [r["scenario"] for r in rows] == expected
    assert len(SCENARIOS) >= 25
    for r in rows:
        assert KEYS <= set(r)
        assert not SCENARIOS[r["scenario"]].known_gap  # the gaps are drifts, not run here
        if SCENARIOS[r["scenario"]].link:  # the host's side of the link, said (issue 32)
            for key, words in (("host_overruns", "host overruns"), ("late_frames", "late")):
                assert isinstance(r[key], int) and (r[key] == 0 or words in r["reaction"]), r
        said = {k: r.get(k) for k in ("scenario", "outcome", "reaction", "host_overruns")}
        assert r["detected"] and r["outcome"] == "detected", said
        assert r["detect_latency_s"] is not None and 0 <= r["detect_latency_s"] < 2.0, r
        # the target: true forces never more than 2 % over their limits
        assert r["Fg_peak_N"] <= 1.02 * r["Fg_max_N"] and r["Fp_peak_N"] <= 1.02 * r["Fp_max_N"]
        assert r["limits_held"] and r["safe_end"], r
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["scenarios"][0]["scenario"] == expected[0]
    # the latched reactions happen where they should
    by = {r["scenario"]: r for r in rows}
    if half == "link":
        assert "SerialLinkError" in by["serial_disconnect"]["reaction"]
    else:
        assert "latched" in by["tissue_slip"]["reaction"]
        assert "latched" in by["controller_exception"]["reaction"]
        assert "latched" in by["device_reset"]["reaction"]
        assert "latched" in by["slip_before_pull"]["reaction"]
