"""The fault campaign: scenarios injected into the closed loop, for every controller.

Each scenario runs the traction profile on the bench (link faults over a pty against the
firmware emulator, on the wall clock) with the supervisor's campaign limits F_g_max = 0.3 N
and F_p_max = 2.4 N (the profile asks for 0.2 N and 2.0 N). A fault starts mid-pull. Reported
per scenario and controller: detected (a supervisor condition or link event that belongs to
the fault, after its onset) and the latency, the reaction, the peak true forces against the
limits, whether the limits held (true forces within 5 %, no command beyond the drivers'
limits) and whether the run ended safely (drivers at rest or tracking normally, forces within
limits, or for a lost link, the device's drivers stopped).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from traction.control.modes import ModeSchedule
from traction.control.pairs import parse_pair
from traction.deprecation import moved_names
from traction.studies.base import RunSpec
from traction.studies.fault_injection import (
    CAMPAIGN_FG_LIMIT_N,
    CAMPAIGN_FP_LIMIT_N,
    SCENARIOS,
    TOLERANCE,
    reference,
    timing,
)
from traction.studies.fault_runs import execute
from traction.studies.protocol import RunStudy, figure_links
from traction.studies.summary import base_summary, run_entry, write_outputs


@dataclasses.dataclass(frozen=True)
class FaultSpec(RunSpec):
    """A fault-campaign run (``extra``: scenario, short): it runs itself (:func:`execute`)."""

    def run(self) -> dict[str, Any]:
        return execute(self)


def specs(
    controller: str,
    out_dir: str | None = None,
    scenarios=None,
    short: bool = False,
    seed: int = 1,
    theta_deg: float = 30.0,
):
    out = []
    for name in scenarios or SCENARIOS:
        sc = SCENARIOS[name]
        if sc.controllers is not None and parse_pair(controller)[0] not in sc.controllers:
            continue
        if short and not sc.short and scenarios is None:
            continue  # (asked for by name, it runs)
        out.append(
            FaultSpec(
                study="faults",
                controller=controller,
                label=name,
                theta_deg=theta_deg,
                seed=seed,
                reference=reference(short),
                schedule=ModeSchedule.constant("joint"),
                duration_s=timing(short)["duration"],
                out_dir=out_dir,
                extra={"scenario": name, "short": short},
            )
        )
    return out


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "**NO**"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def scenarios_table(rows: list[dict]) -> str:
    head = (
        "scenario",
        "controller",
        "detected",
        "latency (s)",
        "reaction",
        "F_g peak (N)",
        "F_p peak (N)",
        "limits held",
        "safe end",
        "outcome",
    )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append(
            "| "
            + " | ".join(
                _fmt(r[k])
                for k in (
                    "scenario",
                    "controller",
                    "detected",
                    "detect_latency_s",
                    "reaction",
                    "Fg_peak_N",
                    "Fp_peak_N",
                    "limits_held",
                    "safe_end",
                    "outcome",
                )
            )
            + " |"
        )
    return "\n".join(lines) + "\n"


def summarize(controller: str, results: list[dict], out: Path) -> dict:
    from traction.plotting import subplots

    # a run refused at its handshake has a scenario row but no log to summarize
    ran = [r for r in results if r["metrics"]]
    summary = base_summary("faults", controller, [run_entry(r) for r in ran])
    rows = [r["scenario_row"] for r in results]
    summary["scenarios"] = rows
    summary["all_safe"] = all(
        r["outcome"] in ("detected", "bounded") and r["limits_held"] and r["safe_end"] for r in rows
    )
    table = (
        f"Limits in force: F_g_max = {CAMPAIGN_FG_LIMIT_N} N, "
        f"F_p_max = {CAMPAIGN_FP_LIMIT_N} N (true forces "
        f"must stay within {100 * TOLERANCE:.0f} %).\n\n" + scenarios_table(rows)
    )
    gaps = sorted({(r["scenario"], r["known_gap"]) for r in rows if r.get("known_gap")})
    if gaps:
        table += "\nKnown gaps (faults this supervisor cannot catch in time):\n\n" + "".join(
            f"- {name}: {why}\n" for name, why in gaps
        )
    write_outputs(out, summary, table, f"fault campaign, controller {controller}")
    fig, ax = subplots(figsize=(9, 4), constrained_layout=True)
    x = np.arange(len(rows))
    ax.bar(
        x - 0.2,
        [r["Fg_peak_N"] / CAMPAIGN_FG_LIMIT_N for r in rows],
        0.4,
        label="F_g peak / F_g_max",
    )
    ax.bar(
        x + 0.2,
        [r["Fp_peak_N"] / CAMPAIGN_FP_LIMIT_N for r in rows],
        0.4,
        label="F_p peak / F_p_max",
    )
    ax.axhline(1 + TOLERANCE, color="r", ls="--", lw=0.8, label=f"limit + {100 * TOLERANCE:.0f} %")
    ax.set_xticks(x, [r["scenario"] for r in rows], rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("peak true force / limit (ratio)")
    ax.legend(fontsize=8)
    ax.set_title(f"Fault campaign: peak forces against the limits ({controller})")
    fig.savefig(out / "faults_peaks.png", dpi=100)
    return summary


class FaultsStudy(RunStudy):
    """Its report: the scenarios of every pair, one table (its tracking errors are those of
    faulty runs: not reported beside the nominal studies')."""

    def report(self, summary: dict[str, dict], out: Path) -> str:
        rows = [r for s in summary.values() for r in s["scenarios"]]
        parts = [
            "## Fault campaign (supervisor in the loop)",
            "",
            f"Limits in force: F_g_max = {CAMPAIGN_FG_LIMIT_N} N, "
            f"F_p_max = {CAMPAIGN_FP_LIMIT_N} N; true forces.",
            "",
            scenarios_table(rows),
            "",
            *figure_links(out, self.name, list(summary)),
        ]
        return "\n".join(parts)

    def errors_report(self, summary: dict[str, dict], out: Path) -> str:
        return ""


STUDY = FaultsStudy(
    "faults", "Fault campaign (supervisor)", specs, summarize, nominal=False, report_order=30
)


#: names this module re-exported before issue 28, and where they live (deprecated here)
_MOVED = {
    "scenario_row": "traction.studies.fault_runs",
    "DRIFT_GAP": "traction.studies.fault_injection",
    "FaultyController": "traction.studies.fault_injection",
    "FaultyPlant": "traction.studies.fault_injection",
    "Scenario": "traction.studies.fault_injection",
}


__getattr__ = moved_names(__name__, _MOVED)
