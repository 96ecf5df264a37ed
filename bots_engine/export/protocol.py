"""A protocol-ready summary of a simulated design, in words, and the manifest that reproduces it.

:func:`design_summary` writes Markdown a protocol or grant can quote: the design (the dynamics the
simulation assumes), the schedule and its calendar, the method and why it is there, the operating
characteristics with their intervals, the verdict against standard Thompson sampling with its Monte
Carlo caveat, the assumptions, and how to reproduce it. Every number in it is read from the
summary and the verdict passed in (nothing is recomputed), so it states what the tables state.
:func:`manifest` is the machine-readable side: the config, the seeds, the versions and the command.
:func:`markdown_html` turns that Markdown (headings, bullets, paragraphs only) into escaped HTML.
"""

from __future__ import annotations

import html
import shlex

from ..common import slug
from ..config import StudyConfig, effective_prior_mode
from ..methods import get_method
from ..provenance import engine_fingerprint, versions
from ..study.summary import StudySummary, format_number, format_percent
from .tables import schedule_warnings
from .units import has_real_unit, real_reading
from .verdict import Verdict

UNITS = "return units of the model: a participant's total daily step count over the episode, as the dynamics define it"


def _interval(m) -> str:
    ci = m.ci95
    return "" if ci is None else f"; 95% interval {format_number(ci[0])} to {format_number(ci[1])}"


def dynamics_words(config: StudyConfig) -> list[str]:
    """What the simulated participants are assumed to be like, one bullet each."""
    d = config.dynamics
    out = [f"Baseline steps per context: {', '.join(format_number(b, 2) for b in d.baseline_steps)}; a generic message "
           f"adds {format_number(d.generic_reward)}, a message tailored to the right context "
           f"{format_number(d.tailored_reward)}, to the wrong one {format_number(d.wrong_tailored_reward)}.",
           f"Habituation grows by {d.habituation_increment:g} per message and decays by {d.habituation_decay:g} a day; "
           f"disengagement grows by {d.disengagement_increment:g} per message and decays by "
           f"{d.disengagement_decay:g}; a participant leaves when disengagement passes {d.disengagement_threshold:g}.",
           f"The context is observed with noise {d.context_noise:g}; the policy sees {', '.join(d.observed_features)}."]
    if d.variant == "stochastic":
        out.append(f"Stochastic variant: habituation and disengagement move randomly ({d.stochastic_kind}, width "
                   f"{d.stochastic_width:g}); step counts scatter with sd {d.step_noise_sd:g}.")
    else:
        out.append("Deterministic variant: participants in the same state respond the same way.")
    return out


def schedule_words(config: StudyConfig) -> list[str]:
    s = config.schedule
    first, _ = s.round_dates(0)
    _, last = s.round_dates(s.num_rounds - 1)
    sizes = list(s.round_sizes)
    return [f"{s.num_rounds} rounds ({s.label}): round 0 is a micro-randomised trial (MRT) of {sizes[0]} participants, "
            f"round 1 a quasi-random (Sobol) round of {sizes[1] if len(sizes) > 1 else 0}, then "
            f"{max(0, s.num_rounds - 2)} optimised rounds of {', '.join(map(str, sizes[2:])) or 'none'} participants: "
            f"{s.total_participants} participants in all.",
            f"Each participant is followed for {s.episode_length} days; {s.days_between_rounds} days separate a round's "
            f"end from the next round's start (for data collection and analysis).",
            f"Calendar: the first cohort starts on {first.isoformat()}, the last ends on {last.isoformat()} "
            f"({s.duration_days} days)."]


def design_summary(config: StudyConfig, summary: StudySummary | None, verdict: Verdict | None = None,
                   command: str | None = None) -> str:
    """The Markdown summary of one simulated design (see the module docstring)."""
    spec = get_method(config.optimiser.method)
    lines = [f"# Protocol summary: {config.name}", "",
             "This summary was written by the BOTS study designer from a simulation of the design below. Its numbers "
             f"are simulated operating characteristics under the stated assumptions, in {UNITS}"
             + (f"; one model unit is taken to be {config.dynamics.real_per_model_unit:g} {config.dynamics.real_unit}"
                if has_real_unit(config.dynamics) else "") + ".", "",
             "## Design and assumptions", ""]
    lines += [f"- {w}" for w in dynamics_words(config)]
    lines += ["", "## Schedule and calendar", ""] + [f"- {w}" for w in schedule_words(config)]
    lines += [f"- Note: {w}." for w in schedule_warnings(config)]
    lines += ["", "## Method and why", "",
              f"- {spec.label}: {spec.help}",
              f"- Parameter space searched: {config.policy.space}" if spec.searches_space else
              "- This method searches no parameter space.",
              f"- Prior of the Thompson sampler: {effective_prior_mode(config)} (fixed: every round starts from the MRT's "
              "fitted prior; update: the prior is refitted to all data before each round).",
              "- It is compared with standard Thompson sampling, TS(Update), run on the same simulated participants "
              "(the same repetition meets the same MRT cohort and random streams), because that is what a study "
              "would run without optimising its parameters.", ""]
    lines += ["## Operating characteristics", ""]
    if summary is None:
        lines += ["- Not simulated yet: run the design to fill this section.", ""]
    else:
        reps = f"over {summary.reps} simulated studies, seed {summary.seed}"
        reading = real_reading(config.dynamics, summary.study_average_return.mean, config.schedule.episode_length)
        lines += [f"- Study-average return {summary.study_average_return.format()} (mean ± SE {reps}"
                  f"{_interval(summary.study_average_return)})" + (f"; {reading}" if reading else "") + ".",
                  f"- Return of the recommended parameters on fresh participants "
                  f"{summary.recommended_return.format()} (mean ± SE{_interval(summary.recommended_return)}).",
                  f"- Participants who disengaged: {format_percent(summary.disengagement_rate.mean)}.",
                  *([f"- Optimal return of these dynamics: {format_number(summary.optimal_return)}."]
                    if summary.optimal_return is not None else []), ""]
    lines += ["## Verdict against standard Thompson sampling", ""]
    if verdict is None:
        lines += ["- No paired comparison was run (the design is the reference itself, or it has not run).", ""]
    else:
        lines += [f"- {verdict.headline()}"]
        warning = verdict.warning()
        lines += [f"- {warning}" if warning else
                  f"- The 95% interval is ± {format_number(verdict.half_width)}, within the target ± "
                  f"{format_number(verdict.width)}: more repetitions would not change the verdict.", ""]
    lines += ["## Reproduce", "",
              f"- `{command or default_command(config, summary.reps if summary else config.repetitions)}` with this "
              "design's TOML (in the manifest) reruns every number above on any machine with the same versions.",
              f"- Engine {engine_fingerprint()}.", ""]
    return "\n".join(lines)


def default_command(config: StudyConfig, reps: int) -> str:
    name = slug(config.name)
    return shlex.join(["bots", "run", f"{name}.toml", "--reps", str(reps), "--seed", str(config.seed)])


def manifest(config: StudyConfig, reps: int, command: str | None = None, extra: dict | None = None) -> dict:
    """What reproduces a result: the config (TOML), the seeds of its repetitions, the versions, the command."""
    return {"design": config.name, "config_toml": config.to_toml(), "seed": config.seed,
            "repetitions": list(range(reps)), "command": command or default_command(config, reps),
            "versions": versions(), **(extra or {})}


def markdown_html(text: str) -> str:
    """The summary's Markdown as HTML: ``#`` headings, ``- `` bullets, paragraphs, ```code``` spans (all escaped)."""
    out: list[str] = []
    bullets: list[str] = []

    def inline(s: str) -> str:
        parts = html.escape(s, quote=False).split("`")
        return "".join(f"<code>{p}</code>" if k % 2 else p for k, p in enumerate(parts))

    def flush() -> None:
        if bullets:
            out.append("<ul>" + "".join(f"<li>{b}</li>" for b in bullets) + "</ul>")
            bullets.clear()

    for line in text.splitlines():
        if line.startswith("- "):
            bullets.append(inline(line[2:]))
            continue
        flush()
        if line.startswith("#"):
            level = min(4, len(line) - len(line.lstrip("#")) + 1)
            out.append(f"<h{level}>{inline(line.lstrip('#').strip())}</h{level}>")
        elif line.strip():
            out.append(f"<p>{inline(line)}</p>")
    flush()
    return "\n".join(out)
