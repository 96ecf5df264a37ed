"""The operating-characteristics report of a sweep: one self-contained HTML file, and its table as CSV.

``build_report(folder)`` reads the sweep folder (the sweep file kept in its results and the stored
task results) and returns the HTML: the summary table per scenario × design × method (study-average
return with SE and 95% interval, paired gain over the reference with its interval and win share,
share of and gap to the scenario's ceiling, the recommendation's return, disengagement, calendar
duration); a Figure-1-style chart per scenario; curves against a varied design field; a design ×
scenario heatmap of the share of each scenario's ceiling, with the best design per scenario and
the max-min robust design marked; a Monte Carlo convergence plot; the failed tasks; and what
reproduces it all - the sweep file, every resolved config, the seeds, the engine and package
versions. It opens offline (plotly is embedded).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..config import ConfigError
from ..export import charts
from ..export.report import Section, html_report
from ..export.verdict import STATUS_SHORT, STATUS_VERB, Pick, format_probability
from ..methods import get_method
from ..provenance import engine_fingerprint
from ..study.summary import format_number
from .analysis import SHARED_DRAWS, design_picks, row_checker, summary_table, tasks_table
from .spec import MAX_TASKS, Sweep, sweep_from_dict
from .store import DB_NAME, DamagedResults, SweepError, open_results, write_atomic


def load_sweep(folder: str | Path, max_tasks: int | None = MAX_TASKS) -> tuple[Sweep, dict[str, dict]]:
    """The sweep stored in a results folder, expanded again, and its stored task results (read-only).

    The folder is never written to. A damaged, altered or foreign results file, a stored sweep file
    that is not valid TOML, a stored row impossible for its task, or a stored sweep of more than
    ``max_tasks`` tasks is one ``ConfigError`` (a :class:`~.store.SweepError` where it is the
    folder's fault) naming the file and what to do; no folder is ``FileNotFoundError``.
    """
    import tomllib

    with open_results(folder) as results:
        meta = results.meta()
        rows = results.rows()
    path = Path(folder) / DB_NAME
    text = meta.get("sweep_toml")
    if not text:
        raise SweepError([f"{path} holds no sweep file; run `bots sweep SWEEP.toml --out {folder}` to store it"])
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError, ValueError) as exc:
        raise DamagedResults([f"{path}: the sweep file stored in it is not valid TOML ({' '.join(str(exc).split())[:120]}"
                              f"); run `bots sweep SWEEP.toml --out {folder}` with the sweep file to store it again"]
                             ) from None
    base = Path(meta.get("sweep_base") or folder)
    source = meta.get("sweep_source") or f"{folder}/sweep"
    try:
        sweep = sweep_from_dict(data, base, source[:500], text, max_tasks=max_tasks)
    except (OSError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise DamagedResults([f"{path}: the folder its sweep's presets were read from ({str(base)[:200]}) cannot be "
                              f"read ({' '.join(str(exc).split())[:120]}); run `bots sweep SWEEP.toml --out {folder}` "
                              "with the sweep file to store it again"]) from None
    check = row_checker(sweep)
    problems = [p for p in (check(k, r) for k, r in rows.items()) if p]
    if problems:
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        raise DamagedResults([f"{path} holds results that cannot be its tasks': {'; '.join(problems[:3])}{more}. "
                              f"Running `bots sweep SWEEP.toml --out {folder}` again moves the file aside, keeps the "
                              f"{len(rows) - len(problems)} valid finished task(s) and runs the rest"])
    return sweep, rows


def _series_label(row) -> str:
    label = get_method(row["method"]).label
    return label if row["space"] == "-" else f"{label}, {row['space']}"


def _mean_se(mean: float, se: float, n: int) -> str:
    return format_number(mean) if n < 2 else f"{format_number(mean)} ± {format_number(se)}"


def _interval(lo: float, hi: float) -> str:
    return "-" if np.isnan(lo) or np.isnan(hi) else f"{format_number(lo)} to {format_number(hi)}"


def _gain_cells(summary: pd.DataFrame) -> list[str]:
    """``+12.3 (1.2 to 23.4)`` per row: the paired gain over the reference and its 95% interval (``-`` where none)."""
    return [("-" if np.isnan(g) else f"{g:+,.1f}" + ("" if np.isnan(a) else f" ({_interval(a, b)})"))
            for g, a, b in zip(summary["gain_over_reference"], summary["gain_lo95"], summary["gain_hi95"])]


def report_table(summary: pd.DataFrame) -> pd.DataFrame:
    """The summary as people read it: formatted numbers, one row per scenario × design × method × space."""
    out = pd.DataFrame({
        "scenario": summary["scenario"], "design": summary["design"],
        "method": [get_method(m).label for m in summary["method"]], "space": summary["space"],
        "reps": summary["reps_done"].astype(str) + " of " + summary["reps_planned"].astype(str),
        "study-average return": [_mean_se(m, s, n) for m, s, n in zip(summary["study_average_return"],
                                                                      summary["study_average_return_se"],
                                                                      summary["reps_done"])],
        "95% interval": [_interval(a, b) for a, b in
                         zip(summary["study_average_return_lo95"], summary["study_average_return_hi95"])],
        "gain over reference": _gain_cells(summary),
        "wins": ["-" if np.isnan(w) else f"{w:.0%}" for w in summary["win_share"]],
        "share of ceiling": ["-" if np.isnan(v) else f"{v:.1%}" for v in summary["share_of_ceiling"]],
        "gap to ceiling": [format_number(v) for v in summary["gap_to_ceiling"]],
        "recommended return": [_mean_se(m, s, n) for m, s, n in zip(summary["recommended_return"],
                                                                    summary["recommended_return_se"],
                                                                    summary["reps_done"])],
        "disengaged": ["-" if np.isnan(v) else f"{v:.1%}" for v in summary["disengagement_rate"]],
        "days": summary["duration_days"],
    })
    return out


def heatmap_figures(summary: pd.DataFrame, spec, picks: list[dict] | None = None) -> list:
    """One design × scenario heatmap of the ceiling share per method and space (not the reference's, if others ran),
    all on one colour scale; ★ only where :func:`~.analysis.design_picks` separates the best design, ≈ on the designs
    that cannot be told from the leader; ◆ (max-min) and ▲ (25th percentile) after a firm robust pick's label. With
    one design there is nothing to pick: no marks."""
    by_key = {(p["method"], p["space"]): p for p in (picks or [])}
    keys = [k for k in dict.fromkeys(zip(summary["method"], summary["space"]))
            if not (k[0] == spec.reference and len(spec.all_methods) > 1)]
    shown = summary[[k in keys for k in zip(summary["method"], summary["space"])]]["share_of_ceiling"]
    finite = shown[np.isfinite(shown)]
    zrange = (float(finite.min()), float(finite.max())) if len(finite) else None
    figs = []
    for method, space in keys:
        sub = summary[(summary["method"] == method) & (summary["space"] == space)]
        designs, scenarios = list(dict.fromkeys(sub["design"])), list(dict.fromkeys(sub["scenario"]))
        z = np.full((len(designs), len(scenarios)), np.nan)
        for _, r in sub.iterrows():
            z[designs.index(r["design"]), scenarios.index(r["scenario"])] = r["share_of_ceiling"]
        if not (z.size and np.isfinite(z).any()):
            continue
        text = [[("-" if not np.isfinite(v) else f"{v:.1%}") for v in row] for row in z]
        p = by_key.get((method, space))
        best: list[int | None] = [None] * len(scenarios)
        tied: list[list[int]] = [[] for _ in scenarios]
        marks: dict[int, str] = {}
        if p is not None:
            for j, sc in enumerate(scenarios):
                pick = p["best"].get(sc)
                if pick is None or pick.leader is None:
                    continue
                if pick.best is not None:
                    best[j] = designs.index(pick.best)
                else:
                    tied[j] = [designs.index(d) for d in pick.tied]
            for pick, mark in ((p["maxmin"], "◆ max-min"), (p["quantile"], "▲ 25th pct")):
                if pick is not None and pick.best is not None:
                    k = designs.index(pick.best)
                    marks[k] = f"{marks.get(k, '')} {mark}".strip()
        label = get_method(method).label + ("" if space == "-" else f", {space}")
        figs.append(charts.robustness_heatmap(z, designs, scenarios, text, best,
                                              title=f"{label}: share of each scenario's ceiling", tied=tied,
                                              row_marks=marks, zrange=zrange))
    return figs


PICKS_NOTE = ("With two designs or more, ★ marks the best design in a scenario only where the paired 95% interval of "
              "its difference to every "
              "other design lies above 0 (repetitions paired by common random numbers); otherwise the tied designs are "
              "marked ≈ and named 'not distinguishable'. ◆ max-min: the design whose worst scenario (mean share of the "
              "ceiling) is best; ▲ 25th pct: the design with the best 25th percentile over repetitions × scenarios "
              "(paired bootstrap of the repetitions). Both are marked only where separated from every rival. "
              "All heatmaps share one colour scale.")


LEADER_VALUE = "leader's value (share of ceiling)"


def picks_table(picks: list[dict], summary: pd.DataFrame) -> pd.DataFrame:
    """Every pick in words, with the study's duration and disengagement beside it."""
    def where(design: str, scenario: str | None, method: str, space: str) -> dict:
        sub = summary[(summary["design"] == design) & (summary["method"] == method) & (summary["space"] == space)]
        if scenario is not None:
            sub = sub[sub["scenario"] == scenario]
        return {"days": int(sub["duration_days"].iloc[0]) if len(sub) else None,
                "disengaged": "-" if not len(sub) else f"{float(sub['disengagement_rate'].mean()):.1%}"}

    rows = []
    for p in picks:
        label = get_method(p["method"]).label + ("" if p["space"] == "-" else f", {p['space']}")
        entries: list[tuple[str, str | None, Pick, dict]] = [(f"best in {s}", s, p["best"][s], {}) for s in p["scenarios"]]
        entries.append(("max-min (best worst scenario)", None, p["maxmin"], p["worst"]))
        if p["quantile"] is not None:
            entries.append(("25th percentile over repetitions × scenarios", None, p["quantile"], p["q25"]))
        for what, scenario, pick, value_of in entries:
            if pick.leader is None:
                continue
            sub = summary[(summary["design"] == pick.leader) & (summary["method"] == p["method"])
                          & (summary["space"] == p["space"])]
            share = (float(sub[sub["scenario"] == scenario]["share_of_ceiling"].iloc[0]) if scenario is not None
                     else value_of[pick.leader])
            rows.append({"method": label, "pick": what, "design": pick.describe(), "leader": pick.leader,
                         LEADER_VALUE: f"{share:.1%}"}
                        | where(pick.leader, scenario, p["method"], p["space"]))
    return pd.DataFrame(rows)


def verdict_table(summary: pd.DataFrame) -> pd.DataFrame:
    """The verdict of every row against the reference, in words (rows of the reference itself are left out)."""
    sub = summary[summary["verdict"] != ""]
    return pd.DataFrame({
        "scenario": sub["scenario"], "design": sub["design"],
        "method": [get_method(m).label for m in sub["method"]], "space": sub["space"],
        "verdict": [STATUS_SHORT.get(v, v) for v in sub["verdict"]],
        "paired gain (95% interval)": _gain_cells(sub),
        "wins": ["-" if np.isnan(w) else f"{w:.0%}" for w in sub["win_share"]],
        "P(gain > margin)": ["-" if np.isnan(p) else format_probability(p) for p in sub["p_gain_above_margin"]],
        "reps": sub["paired_reps"],
        "reps for ± target": [("-" if np.isnan(n) else f"{int(n):,} (± {w:,.1f})") for n, w in
                              zip(sub["reps_needed"], sub["target_half_width"])],
        "reps to separate": ["-" if np.isnan(n) else f"{int(n):,}" for n in sub["reps_to_separate"]],
    })


def mc_warnings(summary: pd.DataFrame) -> list[str]:
    """One line per row whose interval cannot support a decision (:meth:`~bots_engine.export.verdict.Verdict.caveats`,
    kept in the summary's ``mc_warning`` column)."""
    rows = summary[(summary["verdict"] != "") & (summary["mc_warning"] != "")]
    return [f"{r['scenario']} / {r['design']} / {_series_label(r)}: {r['mc_warning']}." for _, r in rows.iterrows()]


def protocol_summary(sweep: Sweep, summary: pd.DataFrame, picks: list[dict]) -> str:
    """The sweep in words a protocol can quote (Markdown): what was run, what each scenario assumes, each design's
    verdict against the reference with its interval, the picks and what they were picked on, the Monte Carlo caveats,
    and how to reproduce it. Every number is read from the summary table."""
    from ..export.protocol import UNITS, schedule_words

    spec = sweep.spec
    ref = get_method(spec.reference).label if spec.reference else None
    lines = [f"# Scenario study: {spec.name}", "", (spec.description + " ") if spec.description else "",
             f"{len(sweep.points)} design(s) × {len(sweep.scenarios)} scenario(s), {spec.repetitions} simulated "
             f"studies (repetitions) each, seed {spec.seed}; returns in {UNITS}.", "", "## Designs", ""]
    for point in sweep.points:
        lines.append(f"- {point.label}: " + " ".join(schedule_words(point.config)))
    lines += ["", "## Scenarios (the dynamics each assumes)", ""]
    lines += [f"- {sc.name}: {sc.description or 'no description'}" for sc in sweep.scenarios]
    if ref:
        lines += ["", f"## Verdict against {ref}", "",
                  f"Paired by repetition (common random numbers); margin {format_number(spec.margin)}; 95% intervals "
                  "(Student's t); P(gain > margin) under the flat-prior posterior of the mean.", ""]
        for _, r in summary[summary["verdict"] != ""].iterrows():
            ci = "" if np.isnan(r["gain_lo95"]) else f" (95% interval {r['gain_lo95']:+,.1f} to {r['gain_hi95']:+,.1f})"
            p = "" if np.isnan(r["p_gain_above_margin"]) else f"; P(gain > margin) {format_probability(r['p_gain_above_margin'])}"
            lines.append(f"- {r['scenario']}, {r['design']}, {_series_label(r)}: {STATUS_VERB.get(r['verdict'], '')} {ref}, "
                         f"gain {r['gain_over_reference']:+,.1f}{ci}, better in {r['win_share']:.0%} of "
                         f"{int(r['paired_reps'])} repetitions{p}; {r['share_of_ceiling']:.1%} of the scenario's "
                         f"ceiling, {r['disengagement_rate']:.1%} disengaged, {int(r['duration_days'])} days.")
    if not picks:
        lines += ["", "## Which design to pick", "", "One design per method: nothing to pick between."]
    else:
        lines += ["", "## Which design to pick", "", PICKS_NOTE, ""]
        for _, r in picks_table(picks, summary).iterrows():
            value = r[LEADER_VALUE]
            lines.append(f"- {r['method']}, {r['pick']}: {r['design']} ({'' if r['design'] == r['leader'] else 'leader '}"
                         f"{r['leader']}: {value} of the ceiling; {r['days']} days, "
                         f"{r['disengaged']} disengaged).")
    warn = mc_warnings(summary) if ref else []
    done = int(summary["reps_done"].sum())
    if done == 0:
        caveat = [f"- No task of this sweep has finished with this engine ({engine_fingerprint()}): results stored by "
                  "another engine version are not reused. Run `bots sweep` on the folder to compute them."]
    else:
        caveat = [f"- {w}" for w in warn] or ["- None: every interval supports its verdict at the target width."]
    lines += ["", "## Monte Carlo caveats", ""] + caveat
    lines += ["", "## Reproduce", "", "- `bots sweep SWEEP.toml --out DIR` with the sweep file in the report's "
              f"Reproduce section reruns every task; engine {engine_fingerprint()}.", ""]
    return "\n".join(lines)


def build_report(folder: str | Path, max_tasks: int | None = MAX_TASKS, loaded: tuple | None = None) -> str:
    """The HTML report of the sweep in ``folder`` (see the module docstring); ``loaded``: :func:`load_sweep`'s result."""
    sweep, rows = loaded if loaded is not None else load_sweep(folder, max_tasks)
    return _report(folder, sweep, rows)[0]


def _report(folder: str | Path, sweep: Sweep, rows: dict[str, dict]) -> tuple[str, pd.DataFrame, str]:
    """``(HTML, summary table, protocol summary)`` of a loaded sweep: each table made once."""
    summary = summary_table(sweep, rows)
    tasks = tasks_table(sweep, rows)
    spec = sweep.spec
    picks = design_picks(sweep, rows, summary, tasks)
    from ..export.protocol import markdown_html

    words = protocol_summary(sweep, summary, picks)
    sections = [Section("Protocol summary", "The study in words; the Markdown file beside this report holds the same "
                        "text.", html=markdown_html(words.split("\n", 2)[2]))]
    sections.append(Section("What was run", (
        f"{spec.description}\n\n" if spec.description else "") + (
        f"{len(sweep.points)} design point(s) × {len(sweep.scenarios)} scenario(s) × {len(spec.all_methods)} method(s) "
        f"× {len(spec.spaces)} space(s), {spec.repetitions} repetition(s) each, seed {spec.seed}: {len(tasks)} tasks, "
        f"{int((tasks['status'] == 'done').sum())} done, {int((tasks['status'] == 'failed').sum())} failed, "
        f"{int((tasks['status'] == 'pending').sum())} not run. Returns are a participant's total daily step count "
        f"over the episode; the study-average return is over every participant, MRT and Sobol included. "
        f"Gains are paired against {get_method(spec.reference).label if spec.reference else 'nothing'} at the same "
        f"repetition. Common random numbers: {SHARED_DRAWS}"),
        tables=[pd.DataFrame([{"scenario": s.name, "what it assumes": s.description} for s in sweep.scenarios])]))
    if spec.reference:
        warn = mc_warnings(summary)
        width = ("± the sweep's half_width " + format_number(spec.half_width) if spec.half_width is not None else
                 "± 2% of the reference's mean return (set half_width in the sweep file)")
        sections.append(Section(f"Verdict: each design against {get_method(spec.reference).label}", (
            f"The paired gain over {get_method(spec.reference).label} (same repetition, common random numbers) with its "
            f"95% interval (Student's t), the share of repetitions it wins, and P(gain > margin): the probability that "
            f"the mean gain exceeds the margin ({format_number(spec.margin)}; set margin in the sweep file) under the "
            f"flat-prior posterior of the mean. 'Beats' and 'worse' need the whole interval beyond the margin. The "
            f"repetitions needed are estimated from the observed spread for an interval {width}.\n\n"
            + ("Monte Carlo warnings:\n\n" + "\n\n".join(f"- {w}" for w in warn) if warn else
               "No Monte Carlo warning: every interval supports its verdict at the target width.")),
            tables=[verdict_table(summary)]))
    sections.append(Section("Operating characteristics", "Mean ± SE over repetitions, the 95% interval of the mean "
                            "(Student's t), the paired gain over the reference with its 95% interval and the share of "
                            "repetitions it wins, and the share of the scenario's ceiling reached.",
                            tables=[report_table(summary)]))
    ceilings = summary.drop_duplicates("scenario")[["scenario", "ceiling", "ceiling_se", "ceiling_method"]]
    sections.append(Section("Each scenario's ceiling", "The best return reachable under the scenario's dynamics: "
                            "exact where the DP applies, else a Monte Carlo lower bound with its standard error.",
                            tables=[ceilings.assign(ceiling=ceilings["ceiling"].map(format_number),
                                                    ceiling_se=ceilings["ceiling_se"].map(format_number))]))
    summary = summary.assign(series=[_series_label(r) for _, r in summary.iterrows()])
    order = {p.label: k for k, p in enumerate(sweep.points)}
    figs = []
    for scenario in dict.fromkeys(summary["scenario"]):
        sub = summary[summary["scenario"] == scenario]
        points = [{"method": r["series"], "schedule": r["design"], "rounds": order[r["design"]],
                   "mean": r["study_average_return"], "se": r["study_average_return_se"]}
                  for _, r in sub.iterrows() if np.isfinite(r["study_average_return"])]
        if points:
            figs.append(charts.schedule_comparison(points, float(sub["ceiling"].iloc[0]),
                                                   title=f"{scenario}: study-average return by design",
                                                   x_title="design (in the sweep's order)"))
    sections.append(Section("By scenario", "One chart per scenario: designs in the sweep's order, one line per method; "
                            "bars ± 1 SE; the dashed black line is the scenario's ceiling.", figures=figs))
    axis_of = {p.label: p.axis_value for p in sweep.points}
    for entry in dict.fromkeys(p.entry for p in sweep.points if p.axis_field):
        sub = summary[summary["entry"] == entry]
        field = sub["axis_field"].iloc[0]
        rows_ = [{"series": f"{r['series']} | {r['scenario']}", "x": axis_of[r["design"]],
                  "mean": r["study_average_return"], "se": r["study_average_return_se"]} for _, r in sub.iterrows()]
        sections.append(Section(f"{entry}: the outcome against {field}", "", figures=[
            charts.axis_curves(rows_, field, f"{entry}: study-average return against {field}")]))
    heat = heatmap_figures(summary, spec, picks)
    sections.append(Section("Which design holds up", "Each cell: the study-average return as a share of that "
                            "scenario's ceiling. " + PICKS_NOTE, figures=heat,
                            tables=[picks_table(picks, summary)] if picks else []))
    done = tasks[tasks["status"] == "done"]
    gains = {}
    if spec.reference:
        from .analysis import verdict_of

        for _, r in summary[summary["verdict"] != ""].iterrows():
            v = verdict_of(done, r["design"], r["scenario"], r["method"], r["space"], spec.reference, spec.margin,
                           spec.half_width)
            if v is not None and v.n > 1:
                gains[f"{r['design']} | {r['scenario']} | {_series_label(r)}"] = v.convergence()
    if len(gains) > 12:  # the twelve least settled estimates
        gains = dict(sorted(gains.items(), key=lambda kv: -(kv[1][-1]["hi95"] - kv[1][-1]["lo95"]))[:12])
    sections.append(Section("Monte Carlo convergence", "The paired gain over the reference after each repetition, "
                            "with its 95% interval: where the bands have settled and stay clear of the margin, more "
                            "repetitions would not change the conclusion.",
                            figures=[charts.gain_convergence(gains, spec.margin)] if gains else []))
    failed = tasks[tasks["status"] == "failed"]
    sections.append(Section("Failed tasks", "None." if failed.empty else f"{len(failed)} task(s) raised; the sweep went "
                            "on without them and they are run again the next time the sweep runs.",
                            tables=[] if failed.empty else [failed[["design", "scenario", "method", "space", "rep",
                                                                    "error"]]]))
    configs = []
    for point in sweep.points:
        for scenario in sweep.scenarios:
            cfg = scenario.apply(point.config)
            configs.append(f"# design {point.label!r}, scenario {scenario.name!r} (each method and space overrides "
                           f"optimiser.method and policy.space; seed {spec.seed}, repetitions 0..{spec.repetitions - 1})\n"
                           + cfg.to_toml())
    sections.append(Section("Reproduce", f"`bots sweep SWEEP.toml --out DIR` with this sweep file reruns every task (the "
                            f"engine {engine_fingerprint()} computed these numbers); `bots run CONFIG.toml --seed "
                            f"{spec.seed} --reps {spec.repetitions}` with a config below and its method reruns one row.",
                            code=sweep.text + "\n\n" + "\n\n".join(configs)))
    html = html_report(f"Scenario study: {spec.name}", sections,
                       subtitle=f"sweep {folder}; {len(tasks)} tasks; seed {spec.seed}")
    return html, summary, words


def write_report(folder: str | Path, out: str | Path, max_tasks: int | None = MAX_TASKS) -> tuple[Path, Path]:
    """Write the HTML report to ``out``, its protocol summary beside it as Markdown (``.md``) and the table as CSV;
    returns the HTML's and the CSV's paths.

    Both are built before anything is written, then written under unique temporary names and moved
    into place: a failed write (a full disk: :class:`~.store.DiskFull`) leaves nothing behind.
    """
    out = Path(out)
    html, summary, words = _report(folder, *load_sweep(folder, max_tasks))
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, lambda f: f.write(html))
    write_atomic(out.with_suffix(".md"), lambda f: f.write(words))
    csv = write_atomic(out.with_suffix(".csv"), lambda f: summary.to_csv(f, index=False))
    return out, csv
