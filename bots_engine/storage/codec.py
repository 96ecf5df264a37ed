"""Exact JSON encodings of the study objects the store keeps: proposals, priors and their ids.

Python's ``json`` writes floats with ``repr`` (the shortest string that reads back to the same
double), so every array survives ``to_dict -> json.dumps -> json.loads -> from_dict`` bit for bit.
NaN and infinity are refused (``allow_nan=False``): a store holds strict JSON only.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, cast

import numpy as np

from ..optimisation.gp import GPSnapshot
from ..optimisation.strategy import CORE_RECORD_KEYS
from ..optimisation.turbo import TrustRegionState
from ..policy.thompson import GaussianPrior
from ..study.core import RoundProposal, TrustRegionView

_VIEW_ARRAYS = ("center_unit", "lower_unit", "upper_unit", "center", "lower", "upper")
_GP_ARRAYS = ("train_x", "train_y", "lengthscales")


def dumps(obj: Any) -> str:
    """Strict, compact JSON (exact floats, no NaN/inf)."""
    return json.dumps(obj, allow_nan=False, separators=(",", ":"))


def _array(x: Any) -> np.ndarray | None:
    return None if x is None else np.asarray(x, dtype=float)


def _list(x: np.ndarray | None) -> list | None:
    return None if x is None else np.asarray(x, dtype=float).tolist()


def prior_id(prior: GaussianPrior) -> str:
    """Content address of a prior: ``"prior-"`` + the first 16 hex digits of the sha256 of its JSON.

    Rounds that start from the same prior (TS(Fixed) after the MRT) share one id, and the phone
    app can check it runs the prior it was given.
    """
    text = json.dumps(prior.to_dict(), allow_nan=False, sort_keys=True, separators=(",", ":"))
    return "prior-" + hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _trust_region_from_dict(data: dict | None) -> TrustRegionView | None:
    if data is None:
        return None
    arrays = {k: np.asarray(data[k], dtype=float) for k in _VIEW_ARRAYS}
    return TrustRegionView(state=TrustRegionState.from_dict(data["state"]), **arrays)


def _gp_from_dict(data: dict | None) -> GPSnapshot | None:
    if data is None:
        return None
    fields = dict(data)
    for k in _GP_ARRAYS:
        fields[k] = np.asarray(fields[k], dtype=float)
    return GPSnapshot(**fields)


def proposal_to_dict(proposal: RoundProposal) -> dict:
    """JSON-ready dict of a :class:`RoundProposal`.

    Keys: ``round_index, phase, size, first_slot, prior {mean (A, F), cov (A, F, F)}, beta (B, 4),
    noise_sd (B, 4), unit (B, d) | None, values (B, d) | None, action_probabilities (4,) | None,
    trust_region | None, gp | None, ask_seconds``.
    """
    return {
        "round_index": int(proposal.round_index), "phase": proposal.phase, "size": int(proposal.size),
        "first_slot": int(proposal.first_slot), "prior": cast(GaussianPrior, proposal.prior).to_dict(),
        "beta": _list(proposal.beta), "noise_sd": _list(proposal.noise_sd), "unit": _list(proposal.unit),
        "values": _list(proposal.values), "action_probabilities": _list(proposal.action_probabilities),
        "trust_region": None if proposal.trust_region is None else proposal.trust_region.to_dict(),
        "gp": None if proposal.gp is None else proposal.gp.to_dict(),
        "ask_seconds": float(proposal.ask_seconds),
        **proposal.details,  # the strategy's own entries (e.g. bots-budget's "split"), after the common ones
    }


def proposal_from_dict(data: dict) -> RoundProposal:
    """The :class:`RoundProposal` that :func:`proposal_to_dict` encoded, arrays bit-identical."""
    return RoundProposal(
        round_index=int(data["round_index"]), phase=str(data["phase"]), size=int(data["size"]),
        first_slot=int(data["first_slot"]), prior=GaussianPrior.from_dict(data["prior"]),
        beta=np.asarray(data["beta"], dtype=float), noise_sd=np.asarray(data["noise_sd"], dtype=float),
        unit=_array(data["unit"]), values=_array(data["values"]),
        action_probabilities=_array(data["action_probabilities"]),
        trust_region=_trust_region_from_dict(data["trust_region"]), gp=_gp_from_dict(data["gp"]),
        ask_seconds=float(data.get("ask_seconds", 0.0)),
        details={k: v for k, v in data.items() if k not in CORE_RECORD_KEYS},
    )
