"""BO strategies as objects: each method's strategy resolves, and a new one is added through the public registration."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pytest

from bots_engine import methods
from bots_engine.methods import MethodSpec, get_method, register_method
from bots_engine.optimisation import strategy as S
from bots_engine.simulation import iterate_study, run_study

TOY = '''
import numpy as np
from bots_engine.optimisation.strategy import BOStrategy


class StayAtBest(BOStrategy):
    """Every participant of a BO round gets the best evaluated point (inside the trust region)."""

    key = "toy-stay"

    def propose(self, ctx, lower, upper, center, incumbent, split):
        best = ctx.X[int(np.argmax(ctx.Y))]
        return np.repeat(np.clip(best, lower, upper)[None], ctx.size, axis=0)
'''


def test_every_bo_method_has_its_strategy_object():
    for spec in methods.METHODS:
        if spec.family in ("sobol", "bots"):
            s = S.get_strategy(spec.proposer)
            assert isinstance(s, S.BOStrategy) and s.key == spec.proposer
    assert S.get_strategy("budget").settings_key == "budget_aware"
    assert S.get_strategy("qei").settings_key is None
    with pytest.raises(ValueError, match="unknown BO strategy 'nope'"):
        S.get_strategy("nope")


def test_a_toy_strategy_in_a_temporary_module_runs_through_the_public_registration(tmp_path, monkeypatch, tiny_config):
    path = tmp_path / "toy_strategy.py"
    path.write_text(TOY, encoding="utf-8")
    spec = importlib.util.spec_from_file_location("toy_strategy", path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "toy_strategy", module)
    spec.loader.exec_module(module)
    monkeypatch.setattr(S, "_STRATEGIES", dict(S._STRATEGIES))  # registrations undone after the test
    monkeypatch.setattr(methods, "_BY_NAME", dict(methods._BY_NAME))
    S.register_strategy(module.StayAtBest())
    register_method(MethodSpec("toy-stay", "bots", "Stay at best", "every BO participant gets the best point so far",
                               proposer="toy-stay", trust_region=True, paper=False))
    cfg = tiny_config.with_overrides(optimiser={"method": "toy-stay"})
    assert get_method(cfg.optimiser.method).proposer == "toy-stay"
    rounds = list(iterate_study(cfg))
    assert [r.phase for r in rounds] == ["mrt", "sobol", "bo", "bo"]
    seen_x = np.concatenate([r.proposal.unit for r in rounds[1:2]])
    seen_y = rounds[1].returns
    best = seen_x[int(np.argmax(seen_y))]
    np.testing.assert_allclose(rounds[2].proposal.unit, np.repeat(best[None], len(rounds[2].returns), axis=0))
    assert np.isfinite(run_study(cfg).metrics["study_average_return"])
    with pytest.raises(ValueError, match="exists already"):
        register_method(MethodSpec("toy-stay", "bots", "Other", "another method under the same name", proposer="qei"))


# ----------------------------------------------------------------------------- the two strategies added with the shape
def _fitted(n: int = 24, d: int = 3, seed: int = 0):
    import torch

    from bots_engine.config import GPConfig
    from bots_engine.optimisation.gp import fit_gp

    rng = np.random.default_rng(seed)
    X = rng.random((n, d))
    Y = 2000 + 600 * np.sin(3 * X[:, 0]) - 300 * (X[:, 1] - 0.4) ** 2 + rng.normal(0, 40, n)
    torch.manual_seed(seed)
    return X, Y, fit_gp(X, Y, GPConfig())


def test_cached_qucb_agrees_with_botorch():
    import torch
    from botorch.acquisition import qUpperConfidenceBound
    from botorch.sampling import SobolQMCNormalSampler

    from bots_engine.optimisation.fast_qei import CachedQUpperConfidenceBound
    from bots_engine.optimisation.gp import DTYPE

    _, _, model = _fitted()
    q, beta = 3, 1.7
    ours = CachedQUpperConfidenceBound(model, beta=beta, q=q, mc_samples=4096, seed=0)
    ref = qUpperConfidenceBound(model, beta=beta, sampler=SobolQMCNormalSampler(sample_shape=torch.Size([4096]), seed=0))
    Xq = torch.rand(8, q, 3, dtype=DTYPE, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        np.testing.assert_allclose(ours(Xq).numpy(), ref(Xq).numpy(), rtol=1e-4)


def test_ucb_weight_follows_the_participants_left():
    from bots_engine.optimisation.strategies.budget_ucb import ucb_weight

    sizes = (10, 10, 10, 10)
    w = [ucb_weight(sizes, k, beta=2.0, power=1.0) for k in range(4)]
    assert w == [2.0 * 0.75, 2.0 * 0.5, 2.0 * 0.25, 0.0]
    assert ucb_weight(sizes, 0, beta=2.0, power=3.0) == pytest.approx(2.0 * 0.75**3)


@pytest.mark.parametrize("key", ["pathwise_ts", "budget_ucb"])
def test_new_strategies_propose_distinct_points_in_the_box_reproducibly(key, tiny_config):
    from bots_engine.optimisation.strategy import ProposalContext

    X, Y, model = _fitted()
    lower, upper = np.full(3, 0.2), np.full(3, 0.7)
    ctx = ProposalContext(round_index=2, size=4, X=X, Y=Y, model=model, lengthscales=np.ones(3),
                          optimiser=tiny_config.optimiser, bo_round_sizes=(4, 4, 4), seed=11)
    s = S.get_strategy(key)
    a = s.propose_in(ctx, (lower, upper), X[int(np.argmax(Y))], Y)
    b = s.propose_in(ctx, (lower, upper), X[int(np.argmax(Y))], Y)
    assert a.shape == (4, 3) and np.all(a >= lower - 1e-9) and np.all(a <= upper + 1e-9)
    np.testing.assert_array_equal(a, b)  # the round's seed decides everything
    assert len({tuple(np.round(p, 6)) for p in a}) > 1  # a batch explores, not one point four times
    if key == "budget_ucb":  # the last BO round exploits: every participant at the GP-mean maximiser
        last = ProposalContext(**{**ctx.__dict__, "round_index": 4})
        c = s.propose_in(last, (lower, upper), X[int(np.argmax(Y))], Y)
        assert np.allclose(c, c[0])


def test_pathwise_ts_gives_each_participant_the_maximiser_of_its_own_path(tiny_config):
    import torch
    from botorch.acquisition.thompson_sampling import PathwiseThompsonSampling

    from bots_engine.optimisation.acquisition import sobol_points
    from bots_engine.optimisation.gp import DTYPE
    from bots_engine.optimisation.strategy import ProposalContext

    X, Y, model = _fitted()
    lower, upper = np.array([0.1, 0.2, 0.3]), np.array([0.6, 0.9, 0.7])
    q, seed, opt = 5, 11, tiny_config.optimiser
    ctx = ProposalContext(round_index=2, size=q, X=X, Y=Y, model=model, lengthscales=np.ones(3), optimiser=opt,
                          bo_round_sizes=(q, q), seed=seed)
    s = S.get_strategy("pathwise_ts")
    x = s.propose_in(ctx, (lower, upper), X[int(np.argmax(Y))], Y)
    assert x.shape == (q, 3) and np.all(x >= lower) and np.all(x <= upper)
    torch.manual_seed(seed)  # the round's seed draws the same q paths again
    acq = PathwiseThompsonSampling(model)
    acq.redraw(batch_size=q)

    def on_paths(points):  # (q, m, d) or (m, d) -> (q, m): path j at the points of participant j (or all)
        with torch.no_grad():
            return acq.samples(torch.as_tensor(points, dtype=DTYPE)).squeeze(-1).numpy()

    own = on_paths(x[:, None, :])[:, 0]
    cand = lower + (upper - lower) * sobol_points(opt.ts_candidates, 3, seed)  # the strategy's candidates
    on_cand = on_paths(cand)
    assert on_cand.shape == (q, opt.ts_candidates)
    np.testing.assert_array_equal(x, cand[on_cand.argmax(axis=1)])  # participant j: path j's best candidate
    np.testing.assert_allclose(own, on_cand.max(axis=1), rtol=1e-12)
    # each participant follows its own path: under path j, participant j's point beats every other participant's
    cross = on_paths(np.repeat(x[None], q, axis=0))  # (path, participant)
    assert np.all(np.diag(cross) >= cross.max(axis=1) - 1e-9)
    # another seed draws other paths, so other points
    other = s.propose_in(ProposalContext(**{**ctx.__dict__, "seed": seed + 1}), (lower, upper), None, Y)
    assert not np.allclose(other, x)


@pytest.mark.parametrize("method", ["turbo-pts", "bots-ucb"])
def test_new_methods_run_a_study_and_resume_identically(method, tiny_config):
    from bots_engine.study.core import RoundOutcome, Study
    from bots_engine.study.simulated import simulate_round

    cfg = tiny_config.with_overrides(optimiser={"method": method})
    full = run_study(cfg)
    assert np.isfinite(full.metrics["study_average_return"])
    study = Study(cfg)
    for _ in range(3):  # pause after round 2 and resume from the stored state
        study.tell(RoundOutcome.from_trajectory(simulate_round(cfg, study.ask(), 0)))
    resumed = Study.from_state_dict(study.state_dict())
    np.testing.assert_array_equal(resumed.ask().unit, study.ask().unit)
