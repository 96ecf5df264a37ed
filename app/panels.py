"""Result panels shared by the simulated run (Design & simulate) and the real study (Run a study).

Both hand over a list of ``bots_engine.export.views.RoundView``; the numbers come from the engine
(``views.posterior_slices`` / ``posterior_surface`` rebuild the GP from its snapshot), the figures
from :mod:`bots_engine.export.charts`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import streamlit as st

from app import push, state
from bots_engine.config import StudyConfig, effective_prior_mode
from bots_engine.export import charts
from bots_engine.export import views as V
from bots_engine.methods import get_method
from bots_engine.optimisation.strategy import get_strategy
from bots_engine.study.summary import format_number

NOISE_COLLAPSED = 1e-3  # a fitted noise variance (standardised) below this: the GP interpolates the returns
NO_GP_REASON = {
    "ts": "TS baselines run plain Thompson sampling with all biases 0: there is no GP and no trust region.",
    "rl": "Deep-RL baselines learn a neural-network policy: there is no GP and no trust region.",
}


def no_gp_reason(config: StudyConfig, views: list[V.RoundView], final_gp) -> str | None:
    """Why there is no GP chart yet (None when there is one)."""
    family = get_method(config.optimiser.method).family
    if family in NO_GP_REASON:
        return NO_GP_REASON[family]
    if any(v.gp is not None for v in views) or final_gp is not None:
        return None
    if family == "sobol":
        return ("Sobol search proposes without a GP; the GP fitted to all its data appears here when the study "
                "has finished.")
    return ("The GP is first fitted to propose round 2 (after the MRT and Sobol rounds); it appears here once "
            "round 2 has been proposed.")


# ----------------------------------------------------------------------------- returns
def returns_chart(views: list[V.RoundView], references: dict | None, optimal: float | None, key: str,
                  title: str = "Mean return per round", unit: str = "model units") -> None:
    done = [v for v in views if v.has_data]
    if not done:
        st.info("No round has data yet.")
        return
    mean = [v.mean_return for v in done]
    se = [float(np.std(v.returns, ddof=1) / np.sqrt(v.size)) if v.size > 1 else 0.0 for v in done]
    fig = charts.returns_by_round([v.round_index for v in done], mean, se, V.cumulative_average(done),
                                  [v.phase for v in done], references, optimal, title=title, unit=unit)
    st.plotly_chart(fig, key=f"chart.{key}.returns")
    text = ("Dots: the round's mean return (± 1 SE over its participants), coloured by phase. Orange: the "
            "study-average return over every participant so far - the primary metric.")
    if references:
        text += " Dotted: the study-average return of the TS baselines, simulated with the same schedule and dynamics."
    if optimal is not None:
        text += " Dashed black: the optimal ceiling of these dynamics."
    elif references is not None:
        text += " (No optimal ceiling: the engine computes it for deterministic dynamics with C observed.)"
    st.caption(text)


def distributions_chart(views: list[V.RoundView], key: str) -> None:
    done = [v for v in views if v.has_data]
    if not done:
        st.info("No round has data yet.")
        return
    fig = charts.return_distributions([v.round_index for v in done], [v.returns for v in done],
                                      [float(np.mean(v.disengaged)) for v in done], [v.phase for v in done])
    st.plotly_chart(fig, key=f"chart.{key}.distributions")


def proposals_chart(config: StudyConfig, views: list[V.RoundView], key: str) -> None:
    space = V.space_of(config)
    values, rounds, returns = V.evaluated_points(views)
    if not len(rounds):
        st.info("No parameter values yet: the MRT, TS and deep-RL rounds run without xTS parameters; BOTS proposes "
                "parameters from round 1 (Sobol) on.")
        return
    best = V.best_so_far(views)
    fig = charts.proposals_over_rounds(rounds, values, space.labels, returns, best)
    st.plotly_chart(fig, key=f"chart.{key}.proposals")
    st.caption("Each dot is one participant's parameter vector, coloured by that participant's return; the red step "
               "line is the best observed point so far.")


# ----------------------------------------------------------------------------- GP and trust region
def gp_section(config: StudyConfig, views: list[V.RoundView], key: str, final_gp=None) -> None:
    reason = no_gp_reason(config, views, final_gp)
    if reason is not None:
        st.info(reason)
        return
    space = V.space_of(config)
    options: list[tuple[str, object, V.RoundView | None]] = [
        (f"round {v.round_index}", v.gp, v) for v in views if v.gp is not None]
    if final_gp is not None:
        options.append(("after the last round", final_gp, None))
    labels = [o[0] for o in options]
    if len(labels) > 1:
        state.valid_choice(f"{key}.gp_round", labels, labels[-1])
        choice = st.select_slider("GP of round", labels, key=f"{key}.gp_round",
                                  help="'round i': the GP fitted to the data before round i, which proposed round i "
                                       "(with that round's trust region); 'after the last round': the GP the "
                                       "recommendation is read from")
    else:
        choice = labels[0]
        st.caption(f"GP of {choice}.")
    _, snap, view = options[labels.index(choice)]
    slices = V.posterior_slices(snap, space)
    train_values = space.from_unit(snap.train_x)
    points = [(train_values[:, j], snap.train_y) for j in range(space.dim)]
    st.plotly_chart(charts.gp_slices(slices, points, title=f"GP posterior mean ± 2 sd through the best point ({choice})"),
                    key=f"chart.{key}.gp_slices")
    note = ("Each panel varies one parameter with the others held at the best point (the evaluated point with the "
            "highest posterior mean, the engine's recommendation rule). Grey: the participants the GP was fitted to "
            "(they differ in the other parameters too). The band is the method's own GP: ± 2 sd of its estimate of "
            "the mean return, not the spread of single participants.")
    if snap.noise_variance < NOISE_COLLAPSED:
        note += (f" This GP fitted almost no observation noise ({snap.noise_variance:.1g} of the returns' variance, "
                 f"from {snap.train_x.shape[0]} points): it passes through single participants' noisy returns, so "
                 "its band is far too narrow near them - the recommendation's interval above is the honest one.")
    st.caption(note)
    c1, c2 = st.columns(2)
    names = list(space.labels)
    state.valid_choice(f"{key}.gp_x", names)
    with c1:
        xname = st.selectbox("x parameter", names, key=f"{key}.gp_x")
    with c2:
        rest = [n for n in names if n != xname]
        state.valid_choice(f"{key}.gp_y", rest)
        yname = st.selectbox("y parameter", rest, key=f"{key}.gp_y")
    i, j = names.index(xname), names.index(yname)
    surface = V.posterior_surface(snap, space, i, j)
    upto = (view.round_index - 1) if view is not None else None
    values, rounds, returns = V.evaluated_points(views, up_to_round=upto)
    if len(rounds) != snap.train_x.shape[0]:  # fall back to the GP's own data
        values, rounds, returns = train_values, np.zeros(snap.train_x.shape[0], dtype=int), snap.train_y
    region = center = proposed = None
    if view is not None and view.trust_region is not None:
        tr = view.trust_region
        region = ((tr.lower[i], tr.lower[j]), (tr.upper[i], tr.upper[j]))
        center = (tr.center[i], tr.center[j])
    if view is not None and view.values is not None:
        proposed = view.values[:, [i, j]]
    st.plotly_chart(charts.gp_contour(surface, values[:, [i, j]], rounds, returns, region, center, proposed,
                                      title=f"GP posterior mean over {xname} and {yname} ({choice})"),
                    key=f"chart.{key}.gp_contour")
    other = [n for n in names if n not in (xname, yname)]
    note = f"Other parameters ({', '.join(other)}) held at the best point. " if other else ""
    if view is not None and view.trust_region is None and get_method(config.optimiser.method).trust_region:
        note += "This round was proposed globally (no trust region yet). "
    legend = ["dots: evaluated participants, coloured by round"]  # only what this chart draws
    if proposed is not None:
        legend.append("crosses: the batch proposed in this round")
    if region is not None:
        legend.append("red box and star: the TuRBO trust region the batch was drawn from, and its centre")
    text = "; ".join(legend)
    st.caption(note + text[0].upper() + text[1:] + ".")


def trust_region_section(config: StudyConfig, views: list[V.RoundView], key: str) -> None:
    with_tr = [v for v in views if v.trust_region is not None]
    if not with_tr:
        if not get_method(config.optimiser.method).trust_region:
            st.info(f"{get_method(config.optimiser.method).label} uses no trust region (only the TuRBO methods do).")
        else:
            st.info("The trust region is set up after the Sobol round; it appears once a TuRBO round has been proposed.")
        return
    space = V.space_of(config)
    spec = get_method(config.optimiser.method)
    strategy = get_strategy(spec.proposer) if spec.fits_gp and spec.proposer else None  # what it adds to each row
    states = [v.trust_region.state for v in with_tr]
    fig = charts.trust_region_lengths([v.round_index for v in with_tr], [s.length for s in states],
                                      [s.last_outcome for s in states], states[0].length_min, states[0].length_max)
    st.plotly_chart(fig, key=f"chart.{key}.tr_lengths")
    rows = []
    for v in with_tr:
        s = v.trust_region.state
        row = {"round": v.round_index, "side length": s.length, "last update": s.last_outcome,
               "successes": s.success_counter, "failures": s.failure_counter,
               "failure tolerance": s.failure_tolerance, "restarts": s.restarts, "best value": s.best_value}
        added = strategy.explain(v.details) if strategy is not None else {}
        if added:
            row = {"round": v.round_index} | added | row
        for n, lo, hi in zip(space.labels, v.trust_region.lower, v.trust_region.upper):
            row[n] = f"{lo:.3g} to {hi:.3g}"
        rows.append(row)
    st.dataframe(pd.DataFrame(rows), hide_index=True, key=f"df.{key}.trust_region",
                 column_config={"side length": st.column_config.NumberColumn(format="%.4g"),
                                "best value": st.column_config.NumberColumn("best return so far", format="%.1f")})
    st.caption("The box each TuRBO round was proposed in (parameter units) and the state that set it: a success "
               "beats the best so far by more than the threshold; enough successes double the side, enough failures "
               "halve it, and below the minimum the region restarts. The GP tab draws the box on the posterior.")
    if strategy is not None and strategy.explanation and any(strategy.explain(v.details) for v in with_tr):
        st.caption(strategy.explanation)


def best_parameters_table(space_kind: str, best: dict) -> None:
    """A real study's best parameters so far (``storage.status(...)["best"]``) with the GP's estimate there."""
    from bots_engine.optimisation.space import parameter_label

    st.markdown("**Best parameters so far** (the evaluated point with the highest GP posterior mean)")
    params = {parameter_label(k): v for k, v in best["values"].items()}
    iv = best["interval"] or {}
    row = params | {"mean return (estimate)": iv.get("estimate"), "95% interval, low": iv.get("lower"),
                    "95% interval, high": iv.get("upper"), "one new participant, low": iv.get("new_lower"),
                    "one new participant, high": iv.get("new_upper")}
    st.dataframe(pd.DataFrame([row]), hide_index=True, key="df.study.best",
                 column_config={k: st.column_config.NumberColumn(format="%.4g") for k in params}
                 | {k: st.column_config.NumberColumn(format="%.1f") for k in row if k not in params})
    if iv:
        st.caption(INTERVAL_NOTE.format(points=iv["points"]))


INTERVAL_NOTE = ("The 95% interval is for the mean return of participants given these parameters (return = total "
                 "daily step count over the episode): from a GP whose noise cannot collapse, corrected for having "
                 "picked the best of {points} evaluated points; in simulated studies it covered the true mean 92% "
                 "of the time right after the Sobol round and 98-100% at the end of a study. One new participant's "
                 "return varies far more: the last two columns.")


def recommendation_caption(config: StudyConfig, rec, interval) -> None:
    """The recommended parameters, in display names, with the honest interval of their mean return."""
    if rec.gp_mean is None:
        return
    labels = V.space_of(config).labels
    text = ("Recommended parameters (the evaluated point with the highest GP posterior mean): "
            + ", ".join(f"{n} = {v:.3g}" for n, v in zip(labels, rec.values)) + ".")
    if interval is not None:
        text += (f" Mean return of participants given them: {format_number(interval.estimate)}, 95% interval "
                 f"{format_number(interval.lower)} to {format_number(interval.upper)} (corrected for picking the best "
                 f"of {interval.points} evaluated points); one new participant's return: "
                 f"{format_number(interval.new_lower)} to {format_number(interval.new_upper)}.")
    st.caption(text)


def job_progress(key: str, kind: str, describe) -> None:
    """A progress bar of the background job this session follows under ``key``, redrawn when the job changes
    (``app/push.py``).

    ``describe(job)`` words the bar; when the job has ended the whole page is drawn again (its results).
    """
    from app.jobs import format_duration

    def _draw() -> None:
        job = state.job_of(key, kind)
        if job is None or not job.running:
            st.rerun()
        push.watch(job)
        eta = job.eta_seconds()
        st.progress(job.fraction, text=describe(job) + (f" - about {format_duration(eta)} left" if eta else ""))

    st.fragment(_draw, run_every=push.every(state.job_of(key, kind)))()


def summary_metrics(cols, items: list[tuple[str, str, str | None]]) -> None:
    for col, (label, value, help_text) in zip(cols, items):
        with col:
            st.metric(label, value, help=help_text)


# ----------------------------------------------------------------------------- the class ceiling
CEILING_HELP = ("The best mean return per participant that the design's parameter space reaches from the MRT prior: a "
                "dense quasi-random search plus local refinement on simulated participants (common random numbers), "
                "the best point then scored on 1,000 fresh ones - what a perfect optimiser could give every "
                "participant after the Sobol round. The bound beside it keeps the MRT and Sobol rounds' own returns: "
                "what the first two rounds cost. Computed once per dynamics, space and prior, then cached.")


def class_ceiling_line(config: StudyConfig, key: str, study_average: float | None = None) -> float | None:
    """The class ceiling of ``config`` from the cache, or a button that estimates it in the background (progress, ETA,
    Stop); returns the study-average bound it implies (None while it is not known), for the returns chart."""
    from bots_engine.methods import get_method as _method
    from bots_engine.simulation.cache import cached_class_ceiling

    if _method(config.optimiser.method).family == "rl":
        return None
    ceiling = cached_class_ceiling(config, compute=False)
    if ceiling is None:
        job = state.job_of(state.CEILING_KEY, "ceiling")
        mine = job is not None and bool(job.configs) and job.configs[0] == config
        if mine and job.running:
            c1, c2 = st.columns([6, 1])
            with c1:
                job_progress(state.CEILING_KEY, "ceiling", lambda j: f"Class ceiling: {j.detail or 'starting'}")
            c2.button("Stop", key=f"btn.{key}.ceiling_stop", on_click=state.stop_job, args=(state.CEILING_KEY, "ceiling"),
                      disabled=not state.may_stop(job), help="stop the search (nothing is cached until it finishes)")
            return None
        if mine and job.status == "stopped":
            st.warning("The class-ceiling search was stopped before it finished; nothing was cached.")
        elif mine and job.status == "failed":
            st.error(f"The class ceiling could not be estimated: {state.md(job.message)}")
        st.button("Estimate the class ceiling", key=f"btn.{key}.ceiling", help=CEILING_HELP,
                  on_click=lambda: state.start_job(state.CEILING_KEY, _ceiling_job(config)))
        st.caption("Class ceiling: not estimated yet for these dynamics and this parameter space (about 1-2 minutes in "
                   "the background, with progress and Stop; then cached).")
        return None
    bound = ceiling.study_bound(config.schedule)
    text = (f"**Class ceiling** {format_number(ceiling.value)} ± {format_number(ceiling.se)} per participant from "
            f"the MRT prior; with this schedule's MRT and Sobol rounds the study average is bounded near "
            f"{format_number(bound)}")
    if study_average is not None and bound > 0:
        text += f" - this study reached {study_average / bound:.0%} of that bound"
    if effective_prior_mode(config) == "update":
        text += " (the prior is updated every round here, so later participants can exceed it)"
    st.markdown(text + "; the Returns chart draws that bound.", help=CEILING_HELP)
    return bound


def _ceiling_job(config: StudyConfig):
    from app.runs import CeilingJob
    from bots_engine.simulation.cache import default_cache_dir

    return CeilingJob(configs=[config], cache_dir=str(default_cache_dir()))
