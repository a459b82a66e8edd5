"""What ``traction compare`` measures across studies: the issues' targets (the MPC on the
observer against the PID, from the summaries), the headline table of the traction profile and
the estimator's and the controller's contributions. Only the studies run per pair count."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from traction.control.pairs import pair_name
from traction.studies import REGISTRY
from traction.studies.summary import fmt

#: pairs compared by default: the baseline, the baseline on the MPCs' estimator (so the
#: estimator's and the controller's contributions separate), and the challengers
DEFAULT_CONTROLLERS = ("pid+paper", "pid+observer", "mpc+observer", "mpc-adaptive+observer")

#: the pairs the targets and the contributions table are about
BASELINE, BASELINE_OBSERVER, CHALLENGER, ADAPTIVE = DEFAULT_CONTROLLERS

#: the study whose figures head the report (and the traction targets)
HEADLINE = "traction"


def resolve(keys, pair: str) -> str | None:
    """The key among ``keys`` that names ``pair``: the same name, else a name that parses to
    the same pair (``pid`` for ``pid+paper``); None if there is none."""
    keys = list(keys)
    if pair in keys:
        return pair
    want = pair_name(pair)
    for k in keys:
        try:
            if pair_name(k) == want:
                return k
        except ValueError:
            continue
    return None


def per_pair(summaries: dict, nominal: bool = False) -> dict:
    """The summaries of the studies run per pair (``{study: {pair: summary}}``); with
    ``nominal``, of those whose runs are nominal (not the fault campaign's). A name the
    registry does not know is taken for a per-pair, nominal study (an older summary's)."""
    out = {}
    for name, per in summaries.items():
        study = REGISTRY.get(name)
        if study is None or (study.per_controller and (study.nominal or not nominal)):
            out[name] = per
    return out


def _w(summary: dict, force: str, kind: str, stat: str) -> str:
    return fmt(summary["worst"][force][kind][stat])


def headline_table(summaries: dict, controllers: Sequence[str]) -> str:
    """Traction profile, pulling phase, worst case over theta and repeats: one row per pair;
    true-force errors (F* - F_true) first, then against the pair's own estimate."""
    if HEADLINE not in summaries:
        return ""
    lines = [
        "| pair | F_p RMS, true (N) | F_p max, true (N) | F_g RMS, true (N) | "
        "F_g max, true (N) | F_p RMS tracking (N) | F_g max tracking (N) | "
        "F_p RMS estimation (N) | F_g RMS estimation (N) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in controllers:
        s = summaries[HEADLINE][c]
        true = [_w(s, f, "tracking_true", st) for f in ("Fp", "Fg") for st in ("rms", "max")]
        lines.append(
            f"| {c} | " + " | ".join(true) + f" | {_w(s, 'Fp', 'tracking', 'rms')}"
            f" | {_w(s, 'Fg', 'tracking', 'max')} | "
            f"{_w(s, 'Fp', 'estimation', 'rms')} | {_w(s, 'Fg', 'estimation', 'rms')} |"
        )
    return "\n".join(lines) + "\n"


def _true(summary: dict, force: str, stat: str) -> float:
    return summary["worst"][force]["tracking_true"][stat]


#: (what changes, from pair, to pair): the estimator's step, the controller's, and both
CONTRIBUTIONS = (
    ("estimator: paper -> observer (PID)", BASELINE, BASELINE_OBSERVER),
    ("controller: PID -> MPC (observer)", BASELINE_OBSERVER, CHALLENGER),
    ("both (PID on the paper's -> MPC on the observer)", BASELINE, CHALLENGER),
)


def contributions(summaries: dict) -> list[dict]:
    """The traction profile's pulling-phase true F_p RMS and F_g max error (worst over theta
    and seeds) of each step of :data:`CONTRIBUTIONS`: from, to and the ratio to / from; a
    step whose pairs were not both compared names the missing one."""
    per = summaries.get(HEADLINE, {})
    rows = []
    for what, a, b in CONTRIBUTIONS:
        ka, kb = resolve(per, a), resolve(per, b)
        row: dict[str, Any] = {"change": what, "from": ka or a, "to": kb or b}
        missing = [p for p, k in ((a, ka), (b, kb)) if k is None]
        if missing:
            row["missing"] = missing
        else:
            for name, f, st in (("Fp_rms_true_N", "Fp", "rms"), ("Fg_max_true_N", "Fg", "max")):
                va, vb = _true(per[ka], f, st), _true(per[kb], f, st)
                row[name] = {"from": va, "to": vb, "ratio": vb / va if va else None}
        rows.append(row)
    return rows


def contributions_table(rows: list[dict]) -> str:
    lines = [
        "| change | pairs | F_p RMS, true (N) | ratio | F_g max, true (N) | ratio |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        pairs = f"{r['from']} -> {r['to']}"
        if "missing" in r:
            miss = f"not compared: no {', '.join(r['missing'])}"
            lines.append(f"| {r['change']} | {pairs} | {miss} | - | - | - |")
            continue
        cells = []
        for name in ("Fp_rms_true_N", "Fg_max_true_N"):
            v = r[name]
            cells += [f"{fmt(v['from'])} -> {fmt(v['to'])}", fmt(v["ratio"], 3)]
        lines.append(f"| {r['change']} | {pairs} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _grasp_max_at(summary: dict, freq: float) -> dict[float, float]:
    return {
        r["theta_deg"]: r["Fg"]["tracking"]["max"]
        for r in summary["runs"]
        if r.get("freq_hz") is not None and abs(r["freq_hz"] - freq) < 1e-9
    }


def targets(summaries: dict) -> list[dict]:
    """The issues' targets, measured from the summaries (same seeds for every pair).

    The traction targets compare ``mpc+observer`` with ``pid+paper`` and with
    ``pid+observer`` on the true forces (F* - F_true; pulling phase, worst over theta and
    seeds); the others compare it with ``pid+paper``. Pairs are found by :func:`resolve` (a
    bare ``pid`` key is ``pid+paper``, ``mpc`` is ``mpc+observer``). A target one of whose
    pairs was compared but not the other is listed with ``value`` None, ``met`` None and the
    ``missing`` pair."""
    rows: list[dict] = []
    pairs = per_pair(summaries)
    keys: list[str] = []
    for per in pairs.values():
        keys += [k for k in per if k not in keys]
    mpc = resolve(keys, CHALLENGER)

    def add(name, pairs, value, op, limit):
        """``value``: a function of the resolved keys, called only when all are present."""
        found = [resolve(keys, p) for p in pairs]
        if all(k is None for k in found):
            return
        row = {"target": name, "value": None, "op": op, "limit": limit, "met": None}
        missing = [p for p, k in zip(pairs, found, strict=True) if k is None]
        if missing:
            row["missing"] = missing
        else:
            v = value(*found)
            row["value"] = v
            row["met"] = v is not None and (v <= limit if op == "<=" else v == limit)
        rows.append(row)

    if HEADLINE in summaries:
        tr = summaries[HEADLINE]

        def ratio(force, stat):
            return lambda a, b: _true(tr[a], force, stat) / _true(tr[b], force, stat)

        add(
            f"traction, pull phase: true F_p RMS, {CHALLENGER} / {BASELINE}",
            (CHALLENGER, BASELINE),
            ratio("Fp", "rms"),
            "<=",
            0.3,
        )
        add(
            f"traction, pull phase: true F_p RMS, {CHALLENGER} / {BASELINE_OBSERVER}",
            (CHALLENGER, BASELINE_OBSERVER),
            ratio("Fp", "rms"),
            "<=",
            0.5,
        )
        add(
            f"traction, pull phase: true F_g max error, {CHALLENGER} / {BASELINE}",
            (CHALLENGER, BASELINE),
            ratio("Fg", "max"),
            "<=",
            0.5,
        )
    if "grasp" in summaries:
        gr = summaries["grasp"]

        def grasp_ratio(a, b):
            ma, mb = _grasp_max_at(gr[a], 0.1), _grasp_max_at(gr[b], 0.1)
            common = [th for th in ma if th in mb]
            return max(ma[th] / mb[th] for th in common) if common else None

        add(
            f"grasp at 1/10 Hz: F_g max tracking, {CHALLENGER} / {BASELINE} (worst theta)",
            (CHALLENGER, BASELINE),
            grasp_ratio,
            "<=",
            0.25,
        )
    if mpc is not None:
        viol = sum(
            s[mpc]["limits"]["input_limit_violations"] + s[mpc]["limits"]["move_limit_violations"]
            for s in pairs.values()
            if mpc in s
        )
        add(
            f"{CHALLENGER}: commands beyond the input or move limits, all runs",
            (CHALLENGER,),
            lambda _: viol,
            "==",
            0,
        )
    nominal = per_pair(summaries, nominal=True)
    if any("runs_tissue_lost" in lim for per in nominal.values() for lim in _limits(per)):
        # every pair, every nominal study: a target can never read "yes" over a lost tissue
        def count(key):
            return lambda *_: sum(
                lim.get(key, 0) for per in nominal.values() for lim in _limits(per)
            )

        every = tuple(dict.fromkeys(k for per in nominal.values() for k in per))
        add(
            "nominal studies, every pair: runs that lost the tissue",
            every,
            count("runs_tissue_lost"),
            "==",
            0,
        )
        add(
            "nominal studies, every pair: MPC fallback steps",
            every,
            count("fallback_steps"),
            "==",
            0,
        )
    if "mismatch" in summaries and mpc in summaries["mismatch"]:
        lv = summaries["mismatch"][mpc]["steady_state_error_by_level_N"]
        worst = max(max(lv[k]["Fg"], lv[k]["Fp"]) for k in ("-50%", "+50%") if k in lv)
        add(
            f"mismatch +-50 %: steady-state error of the holds, {CHALLENGER} (N)",
            (CHALLENGER,),
            lambda _: worst,
            "<=",
            0.01,
        )
        ad = resolve(summaries["mismatch"], ADAPTIVE)
        if ad is not None:
            la = summaries["mismatch"][ad]["steady_state_error_by_level_N"]
            ratio = max(max(la[k]["Fg"] / lv[k]["Fg"], la[k]["Fp"] / lv[k]["Fp"]) for k in lv)
            add(
                "mismatch, every level: adaptive / plain MPC steady-state error (worst force)",
                (ADAPTIVE, CHALLENGER),
                lambda *_: ratio,
                "<=",
                1.0,
            )
            r50 = max(
                max(la[k]["Fg"] / lv[k]["Fg"], la[k]["Fp"] / lv[k]["Fp"])
                for k in ("-50%", "+50%")
                if k in lv
            )
            add(
                "mismatch +-50 %: adaptive / plain MPC steady-state error (worst force)",
                (ADAPTIVE, CHALLENGER),
                lambda *_: r50,
                "<=",
                0.999,
            )
            ra = summaries["mismatch"][ad].get("Fp_true_rms_by_level_N")
            rp = summaries["mismatch"][mpc].get("Fp_true_rms_by_level_N")
            if ra and rp:  # issue 14's figures: the pull's true F_p RMS, worst over theta
                ends = [k for k in ("-50%", "+50%") if k in ra and k in rp]
                worst_a, worst_p = max(ra[k] for k in ends), max(rp[k] for k in ends)
                add(
                    "mismatch +-50 %: adaptive / plain MPC true F_p RMS of the pull (worst)",
                    (ADAPTIVE, CHALLENGER),
                    lambda *_: worst_a / worst_p,
                    "<=",
                    0.7,
                )
                if "+0%" in ra:
                    add(
                        "mismatch +-50 %: adaptive MPC true F_p RMS, worst / its own at 0 %",
                        (ADAPTIVE,),
                        lambda *_: worst_a / ra["+0%"],
                        "<=",
                        1.2,
                    )
    return rows


def _limits(per: dict) -> list[dict]:
    return [s["limits"] for s in per.values() if isinstance(s, dict) and "limits" in s]


def targets_table(rows: list[dict]) -> str:
    lines = ["| target | measured | required | met |", "|---|---|---|---|"]
    for r in rows:
        v = r["value"]
        vs = f"{v:.3f}" if isinstance(v, float) else ("-" if v is None else str(v))
        if r.get("missing"):
            met = f"not measured: no {', '.join(r['missing'])}"
        else:
            met = "yes" if r["met"] else "**NO**"
        lines.append(f"| {r['target']} | {vs} | {r['op']} {r['limit']} | {met} |")
    return "\n".join(lines) + "\n"
