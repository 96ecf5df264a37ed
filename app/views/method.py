"""Method: what a BOTS study does, for the people who approve a study design."""

from __future__ import annotations

import pandas as pd
import streamlit as st

from bots_engine.methods import FAMILY_LABELS, METHODS

BUDGET_EVIDENCE = (
    '**What was chosen, and why.** The explore power $p$, the noise prior and the restart rule were '
    'chosen on seeds that are never reported (seed 1000, 5 repetitions): $p = 3$ had the best total over '
    'R4B60, R14B10 and R122B1 in both spaces and both prior modes; the noise prior and the restart rule '
    'changed the return within noise, and the noise prior is kept because without it the GP passes '
    "through single participants' returns. On held-out seeds (seed 0, 10 repetitions, all 140 "
    'participants; study-average return, mean ± SE):\n'
    '\n'
    '| prior | space | method | R4B60 | R14B10 | R122B1 |\n'
    '|---|---|---|---|---|---|\n'
    '| fixed | β | bots-budget | 2,644 ± 28 | 2,672 ± 11 | 2,717 ± 11 |\n'
    '| fixed | β | TuRBO(qEI) | 2,164 ± 37 | 2,568 ± 19 | 2,661 ± 13 |\n'
    '| fixed | β+σa | bots-budget | 2,665 ± 31 | 2,700 ± 17 | 2,727 ± 15 |\n'
    '| fixed | β+σa | TuRBO(qEI) | 2,474 ± 40 | 2,666 ± 19 | 2,699 ± 16 |\n'
    '| update | β | bots-budget | 2,795 ± 7 | 2,837 ± 5 | 2,857 ± 7 |\n'
    '| update | β | TuRBO(qEI) | 2,584 ± 40 | 2,742 ± 16 | 2,803 ± 17 |\n'
    '| update | β+σa | bots-budget | 2,772 ± 18 | 2,789 ± 15 | 2,822 ± 24 |\n'
    '| update | β+σa | TuRBO(qEI) | 2,728 ± 25 | 2,764 ± 11 | 2,820 ± 16 |\n'
    '\n'
    'With the prior fixed it gains +51 to +501 over TuRBO(qEI) in every cell of the Figure-1 grid, and '
    'its BO participants reach 93-99% of the class ceiling; with the prior updated it gains in 20 of 21 '
    'cells and is nowhere worse by more than one SE. Over β with the prior updated it is the best design '
    'measured, which is why the default design uses it. Over β+σa with the prior updated it gains +188 '
    'at R4B60 but only -13 to +50 from R14B10 on. The full table, three other scenarios and the selection runs '
    'are in '
    'docs/method.md §7.')

st.title("Method")
st.caption("What the simulated and real studies compute. The equations are the ones the engine implements; the "
           "project's own account of the method, with the paper's figures it reproduces, is `docs/method.md` in the "
           "repository.")

st.header("1. The participant model")
st.markdown(
    "Each participant is followed for an **episode** of $L$ days (default 50). Once a day the policy chooses an action "
    "$a$: **0** no message, **1** a generic message, **2** a message tailored to context 0, **3** one tailored to "
    "context 1. The participant's state holds the true context $c \\in \\{0, 1\\}$, habituation $h$ and "
    "disengagement risk $d$. A message is *correct* when $a = 1$ or $a = c + 2$. The reward is the day's step count:")
st.latex(r"""h' = \begin{cases}(1-\delta_h)\,h & a = 0\\ \min(1,\ h + \varepsilon_h) & a \neq 0\end{cases}\qquad
d' = \begin{cases} d & a = 0\\ (1-\delta_d)\,d & \text{correct message}\\
\min(1,\ d + \varepsilon_d) & \text{wrong message}\end{cases}""")
st.latex(r"""s' = \mu_s[c] + (1-h')\,\rho_a,\qquad \rho_0 = 0,\ \rho_1 = \text{generic},\ \rho_{c+2} = \text{tailored},\
\rho_{\text{wrong}} = \rho_3""")
st.markdown("A participant whose risk reaches the threshold ($d' \\ge D_{\\text{threshold}}$) **disengages**: the "
            "episode ends and that day earns nothing. A participant's **return** is the total reward of the episode.")

st.header("2. Extended Thompson sampling (xTS)")
st.markdown("Every participant runs their own Thompson sampler over the four actions. The features are "
            "$x_t = [1, \\text{observed features}]$ (the paper observes C, H, D). Each arm has a Gaussian posterior "
            "$\\mathcal{N}(\\mu_a, \\Sigma_a)$ over linear reward weights. Each day:")
st.latex(r"\tilde\theta_a \sim \mathcal{N}(\mu_a, \Sigma_a),\qquad u_a = \tilde\theta_a^{\top} x_t + \beta_a,\qquad "
         r"a_t = \arg\max_a u_a")
st.markdown("After the reward $r$ is observed, only the chosen arm is updated, with reward-noise sd $\\sigma_a$:")
st.latex(r"\Sigma_a \leftarrow \sigma_a^2\left(x x^{\top} + \sigma_a^2 \Sigma_a^{-1}\right)^{-1},\qquad "
         r"\mu_a \leftarrow \Sigma_a\left(\frac{x\, r}{\sigma_a^2} + \Sigma_a^{-1}\mu_a\right)")
st.markdown(
    "The **action biases** $\\beta_1, \\beta_2, \\beta_3$ (with $\\beta_0 = 0$) shift the sampler towards or away from "
    "each message *before* it has learned anything - e.g. a negative bias on messages protects participants from "
    "habituation and disengagement, which a myopic sampler cannot foresee. Standard TS is xTS with every "
    "$\\beta = 0$. Each participant starts the episode from the round's prior and learns within their episode.")

st.header("3. Priors from a micro-randomised trial")
st.markdown(
    "Round 0 is a **micro-randomised trial (MRT)**: $N_{\\text{MRT}}$ participants (default 10) receive uniformly random "
    "actions for the whole episode. A Bayesian linear regression of reward on $x$, per arm, from the broad prior "
    "$\\mathcal{N}(0, 100\\,I)$ with $\\sigma_Y = 25$, gives the xTS prior of later rounds:")
st.latex(r"\Sigma_a^{\text{MRT}} = \left(\Sigma_0^{-1} + \sigma_Y^{-2} X_a^{\top} X_a\right)^{-1},\qquad "
         r"\mu_a^{\text{MRT}} = \Sigma_a^{\text{MRT}}\left(\Sigma_0^{-1}\mu_0 + \sigma_Y^{-2} X_a^{\top} r_a\right)")
st.markdown(
    "- **TS(Fixed)**: that MRT prior for every later round, all biases 0.\n"
    "- **TS(Update)**: before each later round the prior is refitted by the same regression on *all* data so far "
    "(MRT and every completed round), all biases 0.\n\n"
    "Both are the standard-TS baselines a BOTS design is compared with, on the same participants and rounds.")

st.header("4. BOTS: batch Bayesian optimisation of the xTS parameters")
st.markdown(
    "BOTS treats a participant's return as a noisy function $f(\\theta)$ of the xTS parameters "
    "$\\theta = (\\beta_1, \\beta_2, \\beta_3)$ - optionally with one shared $\\sigma_Y$ or per-action $\\sigma_{Ya}$ - "
    "each mapped linearly onto the unit cube. Round 1 evaluates a scrambled **Sobol** batch of $N_{\\text{init}}$ "
    "parameter vectors (default 10); every later round $i$ proposes a batch of $B_i$ vectors, runs one participant "
    "per vector in parallel, and adds the $B_i$ (vector, return) pairs to the data.")
st.subheader("Gaussian-process surrogate")
st.markdown("Returns are standardised; the GP has a Matérn 5/2 kernel with one lengthscale per parameter (ARD) and "
            "learns a noise variance, because returns are noisy (every xTS run samples):")
st.latex(r"f \sim \mathcal{GP}\big(m,\ k\big),\quad k(\theta, \theta') = s^2\left(1 + \sqrt5\, r + \tfrac53 r^2\right)"
         r"e^{-\sqrt5\, r},\quad r^2 = \sum_j \frac{(\theta_j - \theta'_j)^2}{\ell_j^2},\qquad y = f(\theta) + "
         r"\varepsilon,\ \varepsilon \sim \mathcal{N}(0, \sigma_n^2)")
st.markdown("Hyper-priors (the paper's): $\\ell_j \\sim \\text{Gamma}(3, 6)$, $s^2 \\sim \\text{Gamma}(2, 0.15)$, "
            "noise initialised at sd 0.7; refitted by maximising the marginal likelihood every round.")
st.subheader("Batch acquisition: q-expected improvement")
st.latex(r"\text{qEI}(\theta_1, \dots, \theta_q) = \mathbb{E}\left[\max_{k \le q}\ \max\big(f(\theta_k) - f^{*},\ 0\big)\right]")
st.markdown("estimated by quasi-Monte-Carlo over the joint posterior of the $q$ points and maximised jointly, so the "
            "batch spreads out instead of repeating one point; $f^{*}$ is the best return so far.")
st.subheader("TuRBO: a trust region")
st.markdown(
    "TuRBO searches inside a box centred on the best point, with side $L$ (start 0.8 of the cube, min $0.5^7$, max "
    "1.6) stretched per parameter by the normalised lengthscales:")
st.latex(r"\text{box}_j = \theta^{\text{best}}_j \pm \frac{L\, w_j}{2},\qquad w_j = "
         r"\frac{\ell_j}{\left(\prod_k \ell_k\right)^{1/d}}")
st.markdown(
    "A round that beats the best by more than $10^{-3}\\,|f^*|$ is a success, any other a failure. Three successes in "
    "a row double $L$; $\\lceil\\max(4/B,\\ d/B)\\rceil$ failures in a row halve it; below the minimum the region "
    "restarts (the data are kept). **TuRBO(qEI)** picks the batch by qEI inside the box; **TuRBO(TS)** by Thompson "
    "sampling from the GP on candidates inside it; **BO(qEI)** uses the whole cube; **Sobol** is quasi-random search.")

st.subheader("Budget-aware BOTS (bots-budget)")
st.markdown(
    "Not the paper's method; offered beside it. In a study every participant is a patient, and the primary metric is "
    "their average return - but qEI and TuRBO chase the best point found and spend participants on it. "
    "**BOTS-Budget** knows how many BO participants remain and spends them on the participants:")
st.markdown(
    "- each BO round splits its batch: **exploiting** participants get the maximiser of the GP posterior mean inside "
    "the trust region (what the model believes best, not the luckiest single return); the **exploring** rest get "
    "qEI points, as in TuRBO(qEI);\n"
    "- when a share $r$ of the BO participants remains after the round, it explores $r^{p}$ of its batch "
    "(explore power $p$), counted cumulatively so that rounds of one participant follow the schedule; **the last "
    "round exploits only**;\n"
    "- the trust region is centred on the best posterior mean, and it **does not restart** when too few rounds "
    "remain to use a restart (the side holds at its minimum);\n"
    "- the GP has a Gamma(1.1, 0.05) prior on its noise, so that at 10-20 points it does not pass through single "
    "participants' returns.")
st.latex(r"n^{\text{explore}}_i \approx B_i\, r_i^{\,p},\qquad r_i = "
         r"\frac{\text{BO participants after round } i}{\text{all BO participants}},\qquad "
         r"\theta^{\text{exploit}}_i = \arg\max_{\theta \in \text{box}} \mu_i(\theta)")
st.markdown(BUDGET_EVIDENCE)
st.markdown(
    "**The class ceiling** is the target it is measured against: the best mean return per participant that the "
    "design's parameter space reaches from the MRT prior - a dense quasi-random search plus local refinement on "
    "simulated participants (common random numbers), the best point then scored on 1,000 fresh ones, averaged over "
    "two simulated MRTs (`bots ceiling`, and a button on the Design & simulate and Compare pages). Keeping the MRT "
    "and Sobol rounds' own returns gives the bound on the study average: what the first two rounds cost.")

st.subheader("The recommendation and its interval")
st.markdown(
    "After the last round the engine recommends the evaluated parameter vector with the highest GP posterior mean. "
    "The interval it reports there is for the **mean return of participants given those parameters**, and it is not "
    "the GP's own band: with the 10-30 points of a study's first rounds the methods' GP fits almost no observation "
    "noise and passes through single participants' returns (its band shrinks to a few steps), and the best of many "
    "noisy points is biased upwards (the winner's curse). The reported interval comes from a GP whose noise is "
    "bounded below by half of a nearest-neighbour estimate of the noise, and a bootstrap of picking the best point; "
    "in simulated studies it covered the true mean 92% of the time right after the Sobol round and 98-100% at the end "
    "of a study (the GP's own band: 2% and 68-87%). One new participant's return varies far more; it has its own, "
    "wider interval.")

st.subheader("Every method the engine runs")
st.table(pd.DataFrame([{"method": m.label, "name (CLI, TOML)": m.name, "family": FAMILY_LABELS[m.family],
                        "trust region": "yes" if m.trust_region else "", "what it does": m.help,
                        "from the paper": "yes" if m.paper else "no (modern variant)"} for m in METHODS]))

st.header("5. What is reported")
st.markdown(
    "The primary metric is the **study-average return**: the mean return over *all* participants of the study, MRT "
    "and Sobol included, because every participant's treatment counts. Repeated simulated studies give its mean and "
    "standard error. Also reported: the mean return per round, the return of the final **recommended parameters** "
    "(the evaluated point with the highest GP posterior mean) on fresh simulated participants, the disengagement "
    "rate, the action mix, and - for deterministic dynamics with C observed - the exact **optimal ceiling** "
    "computed by dynamic programming.\n\n"
    "The paper's budget is 140 participants: MRT 10 + Sobol 10 + 120 split into $R$ rounds of $B$ (R4 B60 ... R122 "
    "B1). A round takes a whole episode, so a study lasts rounds $\\times L$ days: beyond about 15 rounds of 50 days "
    "a real study exceeds two years.")
st.header("6. Deep-RL baselines")
st.markdown("REINFORCE, DQN and PPO spend the same participants in the same rounds (the MRT and Sobol rounds are "
            "ordinary rounds for them) and learn between or within rounds; their frozen final policy is scored on "
            "fresh participants. Under a 140-participant budget the study-average return stays below BOTS at "
            "every schedule: REINFORCE (one update per round) barely leaves its random start, DQN needs many short "
            "rounds, and PPO comes closest when there are many small rounds. Without a budget DQN and PPO reach "
            "about 3000, but only after 100-150 *sequential* episodes, i.e. years of study time.")

st.header("7. Glossary")
GLOSSARY = [
    ("return", "steps (summed)", "a participant's total reward over the episode: the sum of the daily step counts s' "
     "(a day without a message still counts its baseline steps; the day a participant disengages counts 0)"),
    ("study-average return", "steps per participant", "the mean return over every participant of the study, MRT and "
     "Sobol rounds included - the primary metric, because every participant is treated"),
    ("post-MRT average", "steps per participant", "the same mean without round 0 (the MRT), as the paper's figures "
     "report it"),
    ("recommended-parameter return", "steps per participant", "the mean return of the recommended parameters on fresh "
     "simulated participants, after the last round"),
    ("mean return at parameters", "steps per participant", "what participants given those parameters return on "
     "average; its 95% interval says where that mean lies, not where one participant's return will"),
    ("optimal ceiling", "steps per participant", "the exact optimum of the dynamics (dynamic programming), for "
     "deterministic dynamics with the true context observed"),
    ("episode", "days", "the time one participant is followed (L, default 50 days); a round lasts one episode"),
    ("round", "-", "one cohort run in parallel; numbered 0..R-1: round 0 the MRT, round 1 the Sobol batch, BO rounds "
     "from round 2 (RxBy: x rounds in all, BO rounds of y participants)"),
    ("MRT", "participants", "micro-randomised trial: round 0, uniformly random messages, whose data give the prior"),
    ("habituation h", "0 to 1", "how used to messages a participant is; a message's effect is scaled by 1 - h"),
    ("disengagement risk d", "0 to 1", "grows with wrong messages; the participant leaves when it reaches the threshold"),
    ("β₁, β₂, β₃", "steps", "xTS action biases: added to each message's sampled utility (negative = send less)"),
    ("σ_Y, σ_Y0..σ_Y3", "steps", "xTS reward-noise sd: how quickly each arm's posterior narrows"),
    ("prior mode", "-", "fixed: the MRT prior in every round; update: refitted to all data before each round"),
    ("trust region", "share of the cube", "TuRBO's search box around the best point; its side halves after failures"),
    ("SE", "as the metric", "standard error of a mean over repetitions: sd / sqrt(repetitions)"),
    ("95% interval", "as the metric", "over repetitions: mean ± t(0.975, n-1) SE; at a recommendation: see §4"),
    ("repetition", "-", "one independent simulated study of the same design with its own seed stream"),
]
st.table(pd.DataFrame(GLOSSARY, columns=["term", "unit", "meaning"]))
