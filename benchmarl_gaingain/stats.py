"""Statistics over episodes: paired sign tests between architectures, Holm's correction over a
family of them, intervals of means.

A candidate architecture and a challenged one play the same role against a
fixed opponent on E episodes that share initial conditions episode by episode,
so each episode is one paired observation. The per-episode metric is the
cumulative number of catches. Two tie rules are reported (``TIE_RULES``): the
sign test on the decisive (non-tied) episodes, the paper's test as its words
and its reference (Smeeton's sign test) read, and the stricter all-episodes test
in which a tie counts as a non-win. Each test is at level alpha on its own (the
paper counts rejected nulls that way); ``holm_adjusted`` says which of a family of
them still reject when the family-wise error is held at alpha.
"""

from dataclasses import asdict, dataclass
import math
from typing import Tuple

import numpy as np
import torch
from scipy import stats as scipy_stats
from scipy.stats import binomtest
from statsmodels.stats.multitest import multipletests
from statsmodels.stats.proportion import proportion_confint

ROLES = ("pursuer", "evader")
CONFIDENCE = 0.95
# How each test treats tied episodes; printed beside every table and figure.
TIE_RULES = {
    "decisive": "ties excluded: H0 P(win | decisive episode) <= 0.5 on wins of wins + losses (sign test; the paper's)",
    "all_episodes": "ties as non-wins: H0 P(win) <= 0.5 on wins of all episodes",
}


def _check_positions(name, pos):
    if not isinstance(pos, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(pos).__name__}")
    if pos.dim() < 3 or pos.shape[-1] != 2:
        agents = "P" if name == "pursuer_pos" else "E"
        raise ValueError(
            f"{name} has shape {tuple(pos.shape)}; expected [*batch, T, {agents}, 2]"
        )


def cumulative_catches(pursuer_pos, evader_pos, catch_radius=0.125):
    """Cumulative catches per episode.

    Sums, over time steps k and evaders e, the indicator
    ``min_p ||q_e(k) - q_p(k)|| <= catch_radius``: an evader within the
    radius of several pursuers still counts once per step, and a distance of
    exactly ``catch_radius`` is a catch.

    Args:
        pursuer_pos: ``[*batch, T, P, 2]`` pursuer positions, ``P >= 1``.
        evader_pos: ``[*batch, T, E, 2]`` evader positions.
        catch_radius: non-negative catch distance.

    Returns:
        ``[*batch]`` int64 tensor of catches.
    """
    _check_positions("pursuer_pos", pursuer_pos)
    _check_positions("evader_pos", evader_pos)
    if pursuer_pos.shape[-2] == 0:
        raise ValueError(
            f"pursuer_pos has shape {tuple(pursuer_pos.shape)}; expected "
            "[*batch, T, P, 2] with P >= 1 (the nearest pursuer is undefined otherwise)"
        )
    if evader_pos.shape[:-2] != pursuer_pos.shape[:-2]:
        expected = (*pursuer_pos.shape[:-2], "E", 2)
        raise ValueError(
            f"evader_pos has shape {tuple(evader_pos.shape)}; expected "
            f"[*batch, T, E, 2] = {expected} to match pursuer_pos "
            f"{tuple(pursuer_pos.shape)}"
        )
    if not catch_radius >= 0:
        raise ValueError(f"catch_radius must be >= 0, got {catch_radius}")

    # Broadcast differences instead of torch.cdist: cdist may switch to the
    # matrix-multiplication formula, whose cancellation error can flip
    # comparisons at exactly catch_radius.
    diff = evader_pos.unsqueeze(-2) - pursuer_pos.unsqueeze(-3)  # [*b, T, E, P, 2]
    nearest = torch.linalg.vector_norm(diff, dim=-1).amin(dim=-1)  # [*b, T, E]
    return (nearest <= catch_radius).sum(dim=(-2, -1))


def _as_1d_array(name, values):
    if isinstance(values, torch.Tensor):
        values = values.detach().cpu().numpy()
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D (one value per episode), got shape {arr.shape}")
    return arr


def paired_outcomes(candidate_metric, challenged_metric, role):
    """Count per-episode wins, losses and ties of the candidate.

    Episode i pairs ``candidate_metric[i]`` with ``challenged_metric[i]``
    (same initial conditions). A pursuer candidate wins with more catches, an
    evader candidate wins with fewer.

    Returns:
        ``(wins, losses, ties)`` as Python ints.
    """
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    cand = _as_1d_array("candidate_metric", candidate_metric)
    chal = _as_1d_array("challenged_metric", challenged_metric)
    if cand.shape != chal.shape:
        raise ValueError(
            "candidate_metric and challenged_metric must be paired episode by "
            f"episode, got lengths {cand.shape[0]} and {chal.shape[0]}"
        )
    more = int(np.count_nonzero(cand > chal))
    fewer = int(np.count_nonzero(cand < chal))
    ties = int(cand.shape[0]) - more - fewer
    if role == "pursuer":
        return more, fewer, ties
    return fewer, more, ties


@dataclass(frozen=True)
class PairedTestResult:
    """Outcome of the one-sided paired tests under both ``TIE_RULES``.

    ``n = wins + losses`` counts decisive episodes only; ``[ci_low, ci_high]`` is
    the ``1 - alpha`` Wilson interval of ``win_rate = wins / n``. The
    ``all_episodes_*`` fields are the same test with ties as non-wins:
    ``wins / (wins + losses + ties)``. When a test has no episode there is no
    evidence either way: its rate and interval are nan, its p-value 1.0 and it
    does not reject.
    """

    wins: int
    losses: int
    ties: int
    n: int
    win_rate: float
    ci_low: float
    ci_high: float
    p_value: float
    rejected: bool
    alpha: float
    all_episodes_win_rate: float
    all_episodes_ci_low: float
    all_episodes_ci_high: float
    all_episodes_p_value: float
    all_episodes_rejected: bool

    def to_dict(self):
        return asdict(self)


def _check_count(name, value):
    if isinstance(value, bool) or int(value) != value or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


def wilson_interval(successes: int, n: int, alpha: float = 0.05) -> Tuple[float, float]:
    """The ``1 - alpha`` Wilson interval of ``successes / n`` (n > 0), within [0, 1] and
    containing the estimate: statsmodels' closed form rounds, e.g. its upper bound for 23 of
    23 is 0.9999999999999999, an interval that excludes its own point estimate."""
    low, high = proportion_confint(successes, n, alpha=alpha, method="wilson")
    estimate = successes / n
    return min(max(float(low), 0.0), estimate), max(min(float(high), 1.0), estimate)


def _binomial_test(wins: int, n: int, alpha: float) -> Tuple[float, float, float, float, bool]:
    """(rate, ci_low, ci_high, p_value, rejected) of H0 P(win) <= 0.5 on ``wins`` of ``n``."""
    if n == 0:
        # binomtest rejects n == 0; with no episode H0 cannot be rejected.
        return math.nan, math.nan, math.nan, 1.0, False
    p_value = float(binomtest(wins, n, 0.5, alternative="greater").pvalue)
    return (wins / n, *wilson_interval(wins, n, alpha=alpha), p_value, bool(p_value <= alpha))


def sign_test(wins, losses, alpha=0.05, ties=0):
    """One-sided exact tests that the candidate wins more than it loses.

    Decisive rule: H0 P(win | decisive episode) <= 0.5 against H1: > 0.5, an
    exact binomial upper tail on ``wins`` out of ``n = wins + losses`` (the sign
    test: tied episodes carry no information about which architecture is
    better). All-episodes rule: the same on ``wins`` out of
    ``wins + losses + ties``, a tie counting as a non-win. H0 is rejected when
    the p-value is <= ``alpha``.
    """
    wins = _check_count("wins", wins)
    losses = _check_count("losses", losses)
    ties = _check_count("ties", ties)
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    n = wins + losses
    win_rate, ci_low, ci_high, p_value, rejected = _binomial_test(wins, n, alpha)
    all_rate, all_low, all_high, all_p, all_rejected = _binomial_test(wins, n + ties, alpha)
    return PairedTestResult(
        wins=wins,
        losses=losses,
        ties=ties,
        n=n,
        win_rate=win_rate,
        ci_low=ci_low,
        ci_high=ci_high,
        p_value=p_value,
        rejected=rejected,
        alpha=alpha,
        all_episodes_win_rate=all_rate,
        all_episodes_ci_low=all_low,
        all_episodes_ci_high=all_high,
        all_episodes_p_value=all_p,
        all_episodes_rejected=all_rejected,
    )


def paired_test(candidate_metric, challenged_metric, role, alpha=0.05):
    """Sign test of the candidate against the challenged architecture in ``role``."""
    wins, losses, ties = paired_outcomes(candidate_metric, challenged_metric, role)
    return sign_test(wins, losses, alpha=alpha, ties=ties)


def holm_adjusted(p_values, alpha=0.05) -> Tuple[np.ndarray, np.ndarray]:
    """Holm's step-down correction of one family of tests: ``(adjusted p-values, rejected)``,
    rejected where the adjusted p-value is <= ``alpha``, which bounds the probability of any
    false rejection in the family by ``alpha`` whatever the dependence between the tests."""
    p = _as_1d_array("p_values", p_values).astype(float)
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    valid = (p >= 0) & (p <= 1)  # False for NaN too
    if not valid.all():
        raise ValueError(f"p_values must lie in [0, 1], got {p[~valid].tolist()}")
    if p.size == 0:
        return p, np.zeros(0, dtype=bool)
    _, adjusted, _, _ = multipletests(p, alpha=alpha, method="holm")
    # the decision from the adjusted values with <=, as each test's own rejection
    return adjusted, adjusted <= alpha


def confidence_interval(values: np.ndarray, confidence: float = CONFIDENCE) -> Tuple[float, float]:
    """Student-t interval of the mean over episodes (a point when every episode agrees)."""
    mean = float(np.mean(values))
    if len(values) < 2:
        return math.nan, math.nan
    sem = float(scipy_stats.sem(values))
    if sem == 0:
        return mean, mean
    low, high = scipy_stats.t.interval(confidence, len(values) - 1, loc=mean, scale=sem)
    return float(low), float(high)
