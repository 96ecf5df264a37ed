"""Every plotly figure of the dashboard and the reports, as pure functions: data in, ``go.Figure`` out.

No streamlit here and no method logic: the numbers come from the rest of the engine (the pages and
the report hand them over as arrays, lists and dicts), so every figure can be tested without a
browser. Reference lines (baselines, the optimal ceiling) are drawn as named traces, so they
appear in the legend and can be toggled. Returns are a participant's total daily step count over
the episode; the axis titles say so.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping, Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

ACTION_LABELS = ("no message", "generic", "tailored to context 0", "tailored to context 1")
ACTION_COLORS = ("#bdbdbd", "#1f77b4", "#2ca02c", "#ff7f0e")
PHASE_COLORS = {"mrt": "#9467bd", "sobol": "#8c564b", "bo": "#1f77b4", "ts": "#17becf", "rl": "#d62728"}
PHASE_LABELS = {"mrt": "MRT", "sobol": "Sobol", "bo": "BO", "ts": "TS", "rl": "deep RL"}
REFERENCE_COLORS = ("#7f7f7f", "#bcbd22", "#e377c2", "#17becf")
OPTIMAL_COLOR = "#222222"  # dashed near-black: no method colour in PALETTE
PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf")
TOY_LABELS = {"ts": "TS", "bots": "BOTS", "q_learning": "Q-learning"}


LEGENDS = {
    "top": dict(orientation="h", yanchor="bottom", y=1.02, x=0),
    "right": dict(orientation="v", yanchor="top", y=1, x=1.02, xanchor="left"),
    "bottom": dict(orientation="h", yanchor="top", y=-0.14, x=0),
}


def _layout(fig: go.Figure, title: str, legend: str = "top", **kw) -> go.Figure:
    margin = dict(l=60, r=20, t=90 if legend == "top" else 60, b=110 if legend == "bottom" else 50)
    fig.update_layout(title=dict(text=title, y=0.98, yanchor="top"), template="plotly_white", margin=margin,
                      legend=LEGENDS[legend], **kw)
    return fig


def _hline(fig: go.Figure, x0, x1, y: float, name: str, color: str, dash: str = "dash", **where) -> None:
    # a line over a single category would have no length: draw it as a wide horizontal tick instead
    single = x0 == x1
    fig.add_trace(go.Scatter(x=[x0, x1], y=[y, y], mode="lines+markers" if single else "lines", name=name,
                             line=dict(color=color, dash=dash, width=2),
                             marker=dict(symbol="line-ew", size=60, line=dict(color=color, width=2)) if single else None,
                             hovertemplate=f"{name}: %{{y:,.1f}}<extra></extra>"), **where)


def _rgba(hex_color: str, alpha: float) -> str:
    h = hex_color.lstrip("#")
    r, g, b = (int(h[i:i + 2], 16) for i in (0, 2, 4))
    return f"rgba({r},{g},{b},{alpha})"


# ----------------------------------------------------------------------------- returns per round
def returns_by_round(rounds: Sequence[int], mean: Sequence[float], se: Sequence[float] | None,
                     cumulative: Sequence[float], phases: Sequence[str], references: Mapping[str, float] | None = None,
                     optimal: float | None = None, title: str = "Mean return per round",
                     unit: str = "model units") -> go.Figure:
    """Per-round mean return (± 1 SE over the round's participants), the study average so far, reference lines.

    ``references``: label -> level (e.g. the TS(Fixed) study-average return); ``optimal``: the
    ceiling, omitted when None; ``unit``: what the returns are counted in (:func:`.units.unit_label`).
    """
    fig = go.Figure()
    rounds = list(rounds)
    mean, phases = list(mean), list(phases)
    fig.add_trace(go.Scatter(x=rounds, y=mean, mode="lines", name="mean return of the round",
                             line=dict(color="#1f77b4"), hoverinfo="skip"))
    for phase in dict.fromkeys(phases):  # one marker trace per phase: the phase colours get a legend
        idx = [k for k, p in enumerate(phases) if p == phase]
        color = PHASE_COLORS.get(phase, "#1f77b4")
        fig.add_trace(go.Scatter(
            x=[rounds[k] for k in idx], y=[mean[k] for k in idx], mode="markers",
            name=f"{PHASE_LABELS.get(phase, phase)} round", marker=dict(color=color, size=10),
            error_y=None if se is None else dict(type="data", array=[se[k] for k in idx], visible=True, thickness=1,
                                                  color=color),
            hovertemplate=f"round %{{x}} ({PHASE_LABELS.get(phase, phase)}): %{{y:,.1f}}<extra></extra>"))
    fig.add_trace(go.Scatter(x=rounds[:len(cumulative)], y=list(cumulative), mode="lines+markers",
                             name="study-average return so far", line=dict(color="#ff7f0e", width=3),
                             hovertemplate="after round %{x}: %{y:,.1f}<extra></extra>"))
    x0, x1 = (min(rounds), max(rounds)) if rounds else (0, 1)
    for k, (label, level) in enumerate((references or {}).items()):
        if level is not None and np.isfinite(level):
            _hline(fig, x0, x1, float(level), label, REFERENCE_COLORS[k % len(REFERENCE_COLORS)], "dot")
    if optimal is not None:
        _hline(fig, x0, x1, float(optimal), "optimal ceiling", OPTIMAL_COLOR)
    if 0 < len(rounds) <= 30:
        fig.update_xaxes(tickmode="array", tickvals=rounds,
                         ticktext=[f"{r}<br>{PHASE_LABELS.get(p, p)}" for r, p in zip(rounds, phases)])
    fig.update_xaxes(title="round (0 = the MRT)")
    fig.update_yaxes(title=f"return: total daily step count over the episode, {unit}")
    return _layout(fig, title)


# ----------------------------------------------------------------------------- GP posterior
def gp_slices(slices: Sequence[Mapping], points: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
              title: str = "GP posterior through the best point") -> go.Figure:
    """Posterior mean ± 2 sd along one slice per parameter (``bots_engine.export.views.posterior_slices``).

    ``points``: optional per-slice ``(parameter values, returns)`` of the evaluated participants,
    drawn as grey dots (they lie off the slice in the other parameters).
    """
    n = len(slices)
    cols = min(n, 4)
    rows = int(np.ceil(n / cols)) if n else 1
    fig = make_subplots(rows=rows, cols=max(cols, 1), subplot_titles=[s.get("label", s["name"]) for s in slices],
                        shared_yaxes=True, horizontal_spacing=0.04, vertical_spacing=0.15)
    for k, s in enumerate(slices):
        r, c = k // cols + 1, k % cols + 1
        x = np.asarray(s["x"], dtype=float)
        mean, sd = np.asarray(s["mean"], dtype=float), np.asarray(s["sd"], dtype=float)
        first = k == 0
        fig.add_trace(go.Scatter(x=x, y=mean + 2 * sd, mode="lines", line=dict(width=0), showlegend=False,
                                 hoverinfo="skip", name="+2 sd"), row=r, col=c)
        fig.add_trace(go.Scatter(x=x, y=mean - 2 * sd, mode="lines", line=dict(width=0), fill="tonexty",
                                 fillcolor="rgba(31,119,180,0.2)", name="mean ± 2 sd", legendgroup="band",
                                 showlegend=first, hoverinfo="skip"), row=r, col=c)
        fig.add_trace(go.Scatter(x=x, y=mean, mode="lines", line=dict(color="#1f77b4", width=2), name="posterior mean",
                                 legendgroup="mean", showlegend=first,
                                 hovertemplate=f"{s.get('label', s['name'])} = %{{x:.3g}}: %{{y:,.1f}}<extra></extra>"),
                      row=r, col=c)
        if points is not None and k < len(points) and len(points[k][0]):
            px, py = points[k]
            fig.add_trace(go.Scatter(x=px, y=py, mode="markers", marker=dict(color="rgba(90,90,90,0.45)", size=6),
                                     name="evaluated participants", legendgroup="pts", showlegend=first,
                                     hovertemplate="%{x:.3g}: %{y:,.1f}<extra></extra>"), row=r, col=c)
        fig.add_trace(go.Scatter(x=[s["center"]], y=[s["center_mean"]], mode="markers",
                                 marker=dict(color="#d62728", size=11, symbol="star"), name="best point",
                                 legendgroup="best", showlegend=first,
                                 hovertemplate="best point: %{x:.3g}, mean %{y:,.1f}<extra></extra>"), row=r, col=c)
    fig.update_yaxes(title="mean return at these parameters", row=1, col=1)
    return _layout(fig, title, legend="right", height=330 * rows + 60)


def gp_contour(surface: Mapping, points: np.ndarray | None = None, point_rounds: np.ndarray | None = None,
               point_returns: np.ndarray | None = None, region: tuple[Sequence[float], Sequence[float]] | None = None,
               center: Sequence[float] | None = None, proposed: np.ndarray | None = None,
               title: str = "GP posterior mean") -> go.Figure:
    """Contour of the posterior mean over two parameters, the evaluated points coloured by round.

    ``surface``: ``bots_engine.export.views.posterior_surface``; ``points`` ``(n, 2)`` with their
    ``point_rounds``; ``region`` = ``(lower (2,), upper (2,))`` of the TuRBO trust region, drawn as a
    box around ``center``; ``proposed`` ``(m, 2)``: the batch proposed in that round.
    """
    xname, yname = surface.get("labels", surface["names"])
    fig = go.Figure()
    fig.add_trace(go.Contour(x=surface["x"], y=surface["y"], z=surface["mean"], colorscale="Viridis",
                             name="posterior mean", colorbar=dict(title="mean", x=1.0, len=0.9),
                             contours=dict(showlabels=True, labelfont=dict(size=10, color="white")),
                             hovertemplate=f"{xname} %{{x:.3g}}<br>{yname} %{{y:.3g}}<br>mean %{{z:,.1f}}<extra></extra>"))
    if points is not None and len(points):
        rounds = np.zeros(len(points)) if point_rounds is None else np.asarray(point_rounds)
        custom = None if point_returns is None else np.asarray(point_returns)
        fig.add_trace(go.Scatter(
            x=points[:, 0], y=points[:, 1], mode="markers", name="evaluated (colour = round)", customdata=custom,
            text=[f"round {int(r)}" for r in rounds],
            marker=dict(color=rounds, colorscale="Reds", cmin=float(np.min(rounds)) - 1.0, cmax=float(np.max(rounds)),
                        size=10, line=dict(color="black", width=1),
                        colorbar=dict(title="round", x=1.12, len=0.9, tickmode="array",
                                      tickvals=sorted({int(r) for r in rounds}))),
            hovertemplate="%{text}<br>%{x:.3g}, %{y:.3g}" + ("<br>return %{customdata:,.1f}" if custom is not None else "")
                          + "<extra></extra>"))
    if proposed is not None and len(proposed):
        fig.add_trace(go.Scatter(x=proposed[:, 0], y=proposed[:, 1], mode="markers", name="proposed in this round",
                                 marker=dict(symbol="x", size=11, color="#ff7f0e", line=dict(width=2))))
    if region is not None:
        (x0, y0), (x1, y1) = region
        fig.add_trace(go.Scatter(x=[x0, x1, x1, x0, x0], y=[y0, y0, y1, y1, y0], mode="lines", name="trust region",
                                 line=dict(color="#d62728", width=3), hoverinfo="skip"))
        if center is not None:
            fig.add_trace(go.Scatter(x=[center[0]], y=[center[1]], mode="markers", name="trust-region centre",
                                     marker=dict(symbol="star", size=14, color="#d62728")))
    fig.update_xaxes(title=xname, range=_padded(surface["x"]))
    fig.update_yaxes(title=yname, range=_padded(surface["y"]))
    return _layout(fig, title, legend="bottom", height=580)


def trust_region_lengths(rounds: Sequence[int], lengths: Sequence[float], events: Sequence[str],
                         length_min: float | None = None, length_max: float | None = None) -> go.Figure:
    """TuRBO side length (unit-cube units, log scale) of each round, marked with the last update's outcome."""
    fig = go.Figure()
    fig.add_trace(go.Scatter(x=list(rounds), y=list(lengths), mode="lines+markers+text", text=list(events),
                             textposition="top center", name="side length", line=dict(color="#d62728"),
                             hovertemplate="round %{x}: %{y:.4g} (%{text})<extra></extra>"))
    if rounds:
        if length_min is not None:
            _hline(fig, min(rounds), max(rounds), length_min, "restart below", "#7f7f7f", "dot")
        if length_max is not None:
            _hline(fig, min(rounds), max(rounds), length_max, "maximum", "#7f7f7f", "dash")
    fig.update_xaxes(title="round", dtick=1)
    ticks = sorted({float(v) for v in [*lengths, length_min, length_max] if v is not None and v > 0})
    fig.update_yaxes(title="side length (share of the cube)", type="log", tickmode="array", tickvals=ticks,
                     ticktext=[f"{v:.3g}" for v in ticks])
    return _layout(fig, "TuRBO trust-region size by round", height=320)


# ----------------------------------------------------------------------------- parameters over rounds
def proposals_over_rounds(rounds: np.ndarray, values: np.ndarray, names: Sequence[str],
                          returns: np.ndarray | None = None, best: tuple[Sequence[int], np.ndarray] | None = None,
                          title: str = "Proposed parameter values by round") -> go.Figure:
    """One panel per parameter: each participant's value against its round (colour = its return).

    ``best``: ``(rounds, values (R, d))`` of the best point after each round, drawn as a line.
    """
    d = len(names)
    fig = make_subplots(rows=d, cols=1, shared_xaxes=True, subplot_titles=list(names), vertical_spacing=0.06)
    for j, name in enumerate(names):
        marker = dict(size=8, line=dict(color="white", width=1))
        if returns is not None:
            marker.update(color=returns, colorscale="Viridis", showscale=j == 0,
                          colorbar=dict(title="return", len=0.8) if j == 0 else None)
        fig.add_trace(go.Scatter(x=rounds, y=values[:, j], mode="markers", marker=marker, name="participant",
                                 legendgroup="p", showlegend=j == 0, customdata=returns,
                                 hovertemplate=f"round %{{x}}: {name} = %{{y:.3g}}"
                                               + ("<br>return %{customdata:,.1f}" if returns is not None else "")
                                               + "<extra></extra>"), row=j + 1, col=1)
        if best is not None and len(best[0]):
            fig.add_trace(go.Scatter(x=list(best[0]), y=np.asarray(best[1])[:, j], mode="lines",
                                     line=dict(color="#d62728", width=2, shape="hv"), name="best so far",
                                     legendgroup="b", showlegend=j == 0), row=j + 1, col=1)
    fig.update_xaxes(title="round", row=d, col=1, dtick=1)
    return _layout(fig, title, legend="right", height=max(320, 190 * d + 80))


# ----------------------------------------------------------------------------- participant days
def participant_days(days: np.ndarray, actions: np.ndarray, habituation: np.ndarray, disengagement: np.ndarray,
                     reward: np.ndarray, title: str, threshold: float | None = None) -> go.Figure:
    """One participant's days: action, habituation and disengagement risk after the day, reward."""
    fig = make_subplots(rows=3, cols=1, shared_xaxes=True, vertical_spacing=0.07,
                        subplot_titles=("action sent", "habituation h and disengagement risk d (after the day)",
                                        "reward (step count)"), row_heights=[0.25, 0.4, 0.35])
    acts = np.asarray(actions, dtype=int)
    fig.add_trace(go.Scatter(x=days, y=[ACTION_LABELS[a] for a in acts], mode="markers", name="action",
                             marker=dict(color=[ACTION_COLORS[a] for a in acts], size=10, symbol="square"),
                             hovertemplate="day %{x}: %{y}<extra></extra>"), row=1, col=1)
    fig.add_trace(go.Scatter(x=days, y=habituation, mode="lines+markers", name="habituation h",
                             line=dict(color="#9467bd")), row=2, col=1)
    fig.add_trace(go.Scatter(x=days, y=disengagement, mode="lines+markers", name="disengagement risk d",
                             line=dict(color="#d62728")), row=2, col=1)
    if threshold is not None and len(days):
        _hline(fig, float(np.min(days)), float(np.max(days)), threshold, "disengagement threshold", "#7f7f7f", "dot",
               row=2, col=1)
    fig.add_trace(go.Bar(x=days, y=reward, name="reward", marker_color="#1f77b4"), row=3, col=1)
    fig.update_yaxes(categoryorder="array", categoryarray=list(ACTION_LABELS), row=1, col=1)
    fig.update_yaxes(range=[0, 1.05], row=2, col=1)
    fig.update_xaxes(title="day of the episode", row=3, col=1)
    return _layout(fig, title, legend="right", height=620)


def cohort_days(actions: np.ndarray, habituation: np.ndarray, disengagement: np.ndarray, reward: np.ndarray,
                present: np.ndarray, title: str, threshold: float | None = None) -> go.Figure:
    """A whole cohort ``(N, L)`` by day: action mix, mean h and d of those still in, mean reward."""
    L = actions.shape[1]
    days = np.arange(L)
    fig = make_subplots(rows=3, cols=1, shared_xaxes=True, vertical_spacing=0.07,
                        subplot_titles=("participants by action (grey hatched: left the study)",
                                        "mean habituation and disengagement risk of those still in",
                                        "mean reward per participant"), row_heights=[0.35, 0.35, 0.3])
    for a, label in enumerate(ACTION_LABELS):
        fig.add_trace(go.Bar(x=days, y=(actions == a).sum(axis=0), name=label, marker_color=ACTION_COLORS[a]),
                      row=1, col=1)
    gone = (~present).sum(axis=0)
    fig.add_trace(go.Bar(x=days, y=gone, name="left the study", marker=dict(color="#f2f2f2", pattern_shape="/",
                                                                             line=dict(color="#999999", width=1))),
                  row=1, col=1)
    n_in = present.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):  # nobody left on a day: no mean (the line ends)
        h = np.where(n_in > 0, np.where(present, habituation, 0.0).sum(axis=0) / n_in, np.nan)
        d = np.where(n_in > 0, np.where(present, disengagement, 0.0).sum(axis=0) / n_in, np.nan)
    fig.add_trace(go.Scatter(x=days, y=h, mode="lines", name="mean habituation h", line=dict(color="#9467bd")),
                  row=2, col=1)
    fig.add_trace(go.Scatter(x=days, y=d, mode="lines", name="mean disengagement risk d", line=dict(color="#d62728")),
                  row=2, col=1)
    if threshold is not None:
        _hline(fig, 0, L - 1, threshold, "disengagement threshold", "#7f7f7f", "dot", row=2, col=1)
    fig.add_trace(go.Scatter(x=days, y=reward.mean(axis=0), mode="lines+markers", name="mean reward",
                             line=dict(color="#1f77b4"), marker=dict(color="#1f77b4")), row=3, col=1)
    fig.update_layout(barmode="stack", legend_traceorder="normal")
    fig.update_yaxes(range=[0, 1.05], row=2, col=1)
    fig.update_xaxes(title="day of the episode", row=3, col=1)
    return _layout(fig, title, legend="right", height=680)


# ----------------------------------------------------------------------------- distributions
def return_distributions(rounds: Sequence[int], returns: Sequence[np.ndarray], disengagement: Sequence[float],
                         phases: Sequence[str], title: str = "Participant returns and disengagement by round") -> go.Figure:
    """Violin (with box) of participants' returns per round and a bar of the round's disengagement rate."""
    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, vertical_spacing=0.08, row_heights=[0.68, 0.32],
                        subplot_titles=("participant returns", "share of participants who disengaged"))
    for r, ret, ph in zip(rounds, returns, phases):
        color = PHASE_COLORS.get(ph, "#1f77b4")
        fig.add_trace(go.Violin(x=np.full(len(ret), r), y=ret, name=f"round {r} ({PHASE_LABELS.get(ph, ph)})",
                                box_visible=True, meanline_visible=True, points="all", jitter=0.3, pointpos=0,
                                line_color=color, fillcolor=_rgba(color, 0.25), marker=dict(size=4),
                                spanmode="hard",  # the density ends at the lowest and highest return observed
                                showlegend=False, scalemode="width", width=0.8), row=1, col=1)
    for ph in dict.fromkeys(phases):  # legend entries for the phase colours
        fig.add_trace(go.Scatter(x=[None], y=[None], mode="markers", name=f"{PHASE_LABELS.get(ph, ph)} round",
                                 marker=dict(color=PHASE_COLORS.get(ph, "#1f77b4"), size=10, symbol="square")),
                      row=1, col=1)
    fig.add_trace(go.Bar(x=list(rounds), y=list(disengagement), name="disengaged",
                         marker_color=[PHASE_COLORS.get(p, "#1f77b4") for p in phases], showlegend=False,
                         hovertemplate="round %{x}: %{y:.0%}<extra></extra>"), row=2, col=1)
    fig.update_yaxes(title="return (daily steps, summed)", rangemode="tozero", row=1, col=1)
    fig.update_yaxes(title="share", tickformat=".0%", rangemode="tozero", row=2, col=1)
    fig.update_xaxes(title="round", dtick=1, row=2, col=1)
    return _layout(fig, title, height=620)


# ----------------------------------------------------------------------------- comparisons
def schedule_comparison(rows: Sequence[Mapping], optimal: float | None = None,
                        title: str = "Study-average return by schedule",
                        x_title: str = "schedule (rounds in all, participants per BO round)") -> go.Figure:
    """The paper's Figure 1: schedule on x (ordered by rounds), one line per method with ± 1 SE bands.

    ``rows``: dicts with ``method`` (label), ``schedule`` (label), ``rounds`` (sort key), ``mean`` and ``se``.
    """
    order = sorted({(r["rounds"], r["schedule"]) for r in rows})
    xs = [s for _, s in order]
    fig = go.Figure()
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for k, m in enumerate(methods):
        color = PALETTE[k % len(PALETTE)]
        pts = sorted(((r["rounds"], r["schedule"], r["mean"], r["se"]) for r in rows if r["method"] == m))
        x = [p[1] for p in pts]
        mean = np.array([p[2] for p in pts], dtype=float)
        se = np.array([p[3] for p in pts], dtype=float)
        fig.add_trace(go.Scatter(x=x + x[::-1], y=list(mean + se) + list((mean - se)[::-1]), fill="toself", mode="lines",
                                 fillcolor=_rgba(color, 0.18), line=dict(width=0), hoverinfo="skip",
                                 name=f"{m} ± 1 SE", legendgroup=m, showlegend=False))
        fig.add_trace(go.Scatter(x=x, y=mean, mode="lines+markers", name=m, legendgroup=m,
                                 line=dict(color=color, width=2), marker=dict(size=8), customdata=se,
                                 error_y=dict(type="data", array=se, visible=True, thickness=1.5, width=6),
                                 hovertemplate=f"{m}, %{{x}}: %{{y:,.1f}} ± %{{customdata:,.1f}}<extra></extra>"))
    if optimal is not None and xs:
        _hline(fig, xs[0], xs[-1], float(optimal), "optimal ceiling", OPTIMAL_COLOR)
    fig.update_xaxes(title=x_title, type="category", categoryorder="array", categoryarray=xs)
    fig.update_yaxes(title="study-average return (mean ± 1 SE)")
    return _layout(fig, title, legend="right", height=480)


def toy_curves(curves: Mapping[str, np.ndarray], optimal: float, title: str) -> go.Figure:
    """Mean return per episode of each toy-MDP method (``*_as_run`` dotted) and the optimal return."""
    fig = go.Figure()
    keys = [k for k in curves if not k.endswith("_beta")]
    base = [k for k in keys if not k.endswith("_as_run")]
    episodes = 0
    for k, name in enumerate(base):
        color = PALETTE[k % len(PALETTE)]
        label = TOY_LABELS.get(name, name)
        for key, dash, suffix in ((name, "solid", " (policy learned so far)"), (f"{name}_as_run", "dot",
                                                                               " (episodes as run)")):
            if key not in curves:
                continue
            c = np.atleast_2d(np.asarray(curves[key], dtype=float))
            episodes = max(episodes, c.shape[1])
            fig.add_trace(go.Scatter(x=np.arange(1, c.shape[1] + 1), y=c.mean(axis=0), mode="lines",
                                     name=label + suffix, line=dict(color=color, dash=dash, width=2 if dash == "solid" else 1.5),
                                     legendgroup=name))
    if episodes:
        _hline(fig, 1, episodes, float(optimal), "optimal return", OPTIMAL_COLOR)
    fig.update_xaxes(title="episode")
    fig.update_yaxes(title="return of the episode (mean over repetitions)")
    return _layout(fig, title, legend="right", height=460)


# ----------------------------------------------------------------------------- study plan
def plan_timeline(rounds: Sequence[Mapping], title: str = "Study timeline") -> go.Figure:
    """One bar per round from its cohort's first to last day; ``rounds``: dicts with ``round``, ``phase``,
    ``start`` and ``end`` (dates) and ``participants``."""
    fig = go.Figure()
    by_phase: dict[str, list[Mapping]] = {}
    for r in rounds:
        by_phase.setdefault(r["phase"], []).append(r)
    for phase, rs in by_phase.items():
        start = [_as_date(r["start"]) for r in rs]
        end = [_as_date(r["end"]) for r in rs]
        ms = [((e - s).days + 1) * 86_400_000 for s, e in zip(start, end)]
        fig.add_trace(go.Bar(
            base=[s.isoformat() for s in start], x=ms, y=[f"round {r['round']}" for r in rs], orientation="h",
            name=PHASE_LABELS.get(phase, phase), marker_color=PHASE_COLORS.get(phase, "#1f77b4"),
            customdata=[[r["participants"], s.isoformat(), e.isoformat()] for r, s, e in zip(rs, start, end)],
            hovertemplate="%{y}: %{customdata[0]} participants<br>%{customdata[1]} to %{customdata[2]}<extra></extra>"))
    labels = [f"round {r['round']}" for r in rounds]
    fig.update_xaxes(type="date", title="date")
    fig.update_yaxes(categoryorder="array", categoryarray=labels[::-1], title=None)
    return _layout(fig, title, height=max(260, 28 * len(rounds) + 120), barmode="overlay")


def _padded(values, share: float = 0.03) -> list[float]:
    """An axis range a little wider than the values, so markers at the bounds are drawn whole."""
    lo, hi = float(np.min(values)), float(np.max(values))
    pad = (hi - lo) * share or 1.0
    return [lo - pad, hi + pad]


def _as_date(x) -> dt.date:
    return x if isinstance(x, dt.date) else dt.date.fromisoformat(str(x))


# ----------------------------------------------------------------------------- scenario studies
def robustness_heatmap(z: np.ndarray, designs: Sequence[str], scenarios: Sequence[str],
                       text: Sequence[Sequence[str]] | None = None, best: Sequence[int | None] | None = None,
                       title: str = "Share of each scenario's ceiling",
                       tied: Sequence[Sequence[int]] | None = None, row_marks: Mapping[int, str] | None = None,
                       zrange: tuple[float, float] | None = None) -> go.Figure:
    """Design (rows) × scenario (columns) heatmap of ``z`` (e.g. the share of the scenario's ceiling reached).

    ``text``: each cell's label; ``best[j]``: the row of the best design in scenario ``j`` (its cell
    gets a ★), None where no design is separated from the others; ``tied[j]``: the rows that cannot
    be told apart from the leader of scenario ``j`` (their cells get ≈); ``row_marks``: marks after a row's label
    (the robust picks);
    ``zrange``: the colour scale's ends (one scale for several heatmaps), else this one's range.
    """
    z = np.asarray(z, dtype=float)
    marks = dict(row_marks or {})
    labels = [f"{d}  {marks[k]}" if k in marks else d for k, d in enumerate(designs)]
    if text is not None:
        rows: list[list[str]] = [list(row) for row in text]
        for j, group in enumerate(tied or []):
            if len(group) > 1:
                for i in group:
                    rows[i][j] = f"≈ {rows[i][j]}"
        for j, star in enumerate(best or []):
            if star is not None:
                rows[star][j] = f"★ {rows[star][j]}"
        text = rows
    finite = z[np.isfinite(z)]
    lo, hi = zrange if zrange is not None else ((float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0))
    fig = go.Figure(go.Heatmap(z=z, x=list(scenarios), y=labels, colorscale="Viridis", zmin=lo, zmax=hi,
                               colorbar=dict(title="share", tickformat=".0%"),
                               text=text, texttemplate="%{text}" if text is not None else None,
                               hovertemplate="%{y}<br>%{x}: %{z:.1%}<extra></extra>"))
    fig.update_yaxes(autorange="reversed", title=None)
    fig.update_xaxes(title="scenario")
    return _layout(fig, title, legend="bottom", height=max(320, 60 * len(designs) + 200))


def convergence(series: Mapping[str, Sequence[float]], title: str = "Monte Carlo convergence") -> go.Figure:
    """The running mean (± 1 SE) of each series against the number of repetitions it is based on."""
    fig = go.Figure()
    for k, (name, values) in enumerate(series.items()):
        v = np.asarray(values, dtype=float)
        if v.size == 0:
            continue
        n = np.arange(1, v.size + 1)
        mean = np.cumsum(v) / n
        var = np.array([np.var(v[:i], ddof=1) if i > 1 else np.nan for i in n])
        se = np.sqrt(var / n)
        color = PALETTE[k % len(PALETTE)]
        fig.add_trace(go.Scatter(x=np.concatenate([n, n[::-1]]), y=np.concatenate([mean + se, (mean - se)[::-1]]),
                                 fill="toself", fillcolor=_rgba(color, 0.15), line=dict(width=0), hoverinfo="skip",
                                 showlegend=False, legendgroup=name))
        fig.add_trace(go.Scatter(x=n, y=mean, mode="lines+markers", name=name, line=dict(color=color),
                                 legendgroup=name, hovertemplate=f"{name}, %{{x}} reps: %{{y:,.1f}}<extra></extra>"))
    fig.update_xaxes(title="repetitions", dtick=1 if max((len(v) for v in series.values()), default=0) <= 20 else None)
    fig.update_yaxes(title="study-average return estimate (± 1 SE)")
    return _layout(fig, title, legend="right", height=420)


def gain_convergence(series: Mapping[str, Sequence[Mapping]], margin: float = 0.0,
                     title: str = "Monte Carlo convergence of the paired gain") -> go.Figure:
    """The paired gain's estimate and 95% band after each repetition, per series, with the margin as a dashed line.

    ``series``: label -> rows with ``reps``, ``gain``, ``lo95``, ``hi95`` (:meth:`Verdict.convergence`).
    """
    fig = go.Figure()
    for k, (name, rows) in enumerate(series.items()):
        if not rows:
            continue
        n = np.array([r["reps"] for r in rows])
        lo, hi = np.array([r["lo95"] for r in rows]), np.array([r["hi95"] for r in rows])
        color = PALETTE[k % len(PALETTE)]
        fig.add_trace(go.Scatter(x=np.concatenate([n, n[::-1]]), y=np.concatenate([hi, lo[::-1]]), fill="toself",
                                 fillcolor=_rgba(color, 0.15), line=dict(width=0), hoverinfo="skip", showlegend=False,
                                 legendgroup=name))
        fig.add_trace(go.Scatter(x=n, y=[r["gain"] for r in rows], mode="lines+markers", name=name,
                                 line=dict(color=color), legendgroup=name,
                                 hovertemplate=f"{name}, %{{x}} reps: %{{y:+,.1f}}<extra></extra>"))
    fig.add_hline(y=margin, line=dict(color="black", dash="dash", width=1),
                  annotation_text="margin" if margin else "no gain", annotation_position="bottom right")
    fig.update_xaxes(title="repetitions")
    fig.update_yaxes(title="paired gain over the reference (95% interval)")
    return _layout(fig, title, legend="right", height=420)


def axis_curves(rows: Sequence[Mapping], field: str, title: str) -> go.Figure:
    """The outcome against a design field (MRT size, budget, rounds): one line per series, ± 1 SE bars.

    ``rows``: dicts with ``series``, ``x`` (the field's value), ``mean`` and ``se``.
    """
    fig = go.Figure()
    for k, name in enumerate(dict.fromkeys(r["series"] for r in rows)):
        pts = [r for r in rows if r["series"] == name]
        color = PALETTE[k % len(PALETTE)]
        fig.add_trace(go.Scatter(x=[str(r["x"]) for r in pts], y=[r["mean"] for r in pts], mode="lines+markers",
                                 name=name, line=dict(color=color), marker=dict(color=color),
                                 error_y=dict(type="data", array=[r["se"] for r in pts], visible=True, color=color)))
    fig.update_xaxes(title=field, type="category")
    fig.update_yaxes(title="study-average return (mean ± 1 SE)")
    return _layout(fig, title, legend="right", height=420)


def fit_check(label: str, x: Sequence, observed: Sequence[float], expected: Sequence[float], lo: Sequence[float],
              hi: Sequence[float], x_title: str, y_title: str, p_value: float, misfit: bool) -> go.Figure:
    """One posterior predictive check: the log's summary against the fitted world's replays (mean and 95% band).

    Over days (numbers on x) the band is a ribbon; over categories it is an error bar per category.
    """
    fig = go.Figure()
    xs = list(x)
    band = _rgba(PALETTE[0], 0.2)
    if all(isinstance(v, (int, float)) for v in xs):
        fig.add_trace(go.Scatter(x=xs + xs[::-1], y=list(hi) + list(lo)[::-1], fill="toself", mode="lines",
                                 line=dict(width=0),
                                 fillcolor=band, name="fitted world: 95% of replays", hoverinfo="skip"))
        fig.add_trace(go.Scatter(x=xs, y=list(expected), mode="lines", line=dict(color=PALETTE[0]),
                                 name="fitted world: mean of replays"))
        mode = "lines+markers"
    else:
        up = [h - e for h, e in zip(hi, expected)]
        down = [e - lo_ for e, lo_ in zip(expected, lo)]
        fig.add_trace(go.Scatter(x=xs, y=list(expected), mode="markers", marker=dict(color=PALETTE[0], size=9),
                                 error_y=dict(type="data", array=up, arrayminus=down, color=PALETTE[0], thickness=2),
                                 name="fitted world: mean and 95% of replays"))
        mode = "markers"
    fig.add_trace(go.Scatter(x=xs, y=list(observed), mode=mode, line=dict(color="#222"),
                             marker=dict(size=7, color="#222", symbol="diamond"), name="the log"))
    verdict = "misfit" if misfit else "consistent"
    _layout(fig, f"{label}<br><sup>p = {p_value:.3f}: {verdict}</sup>")
    fig.update_xaxes(title=x_title)
    fig.update_yaxes(title=y_title)
    return fig


def mrt_size_curves(rows: Sequence[Mapping], target_power: float | None = None,
                    target_identified: float | None = None, title: str = "") -> go.Figure:
    """How big must the MRT be: per size, the simulated power of the proximal-effect test (with 2 MC standard
    errors) beside the closed-form formula's where it applies, and the least share of MRTs identifying a parameter.

    ``rows``: :meth:`bots_engine.calibration.mrt_size.SizeRow.to_dict` records.
    """
    fig = make_subplots(rows=1, cols=2, subplot_titles=("Power of the proximal-effect test",
                                                        "Fit: least share of MRTs identifying a parameter"))
    n = [r["participants"] for r in rows]
    power = [r["power"] for r in rows]
    se = [2 * r["power_se"] for r in rows]
    fig.add_trace(go.Scatter(x=n, y=power, mode="lines+markers", name="simulated (WCLS), ±2 MC se",
                             line=dict(color=PALETTE[0]), error_y=dict(type="data", array=se)), row=1, col=1)
    formula = [r.get("formula_power") for r in rows]
    if any(v is not None for v in formula):
        fig.add_trace(go.Scatter(x=n, y=formula, mode="lines+markers", name="closed-form formula",
                                 line=dict(color=PALETTE[1], dash="dot")), row=1, col=1)
    least = [min(r["identified_share"].values()) if r.get("identified_share") else None for r in rows]
    fig.add_trace(go.Scatter(x=n, y=least, mode="lines+markers", name="least share identified",
                             line=dict(color=PALETTE[2])), row=1, col=2)
    if target_power is not None:
        _hline(fig, min(n), max(n), target_power, "target power", "#888", row=1, col=1)
    if target_identified is not None:
        _hline(fig, min(n), max(n), target_identified, "target share", "#888", row=1, col=2)
    fig.update_yaxes(range=[0, 1.05])
    fig.update_xaxes(title="MRT participants")
    _layout(fig, title, legend="bottom", height=480)
    return fig.update_layout(legend=dict(y=-0.22))  # below the x-axis titles
