import math

import numpy as np
import pytest
import torch

from benchmarl_gaingain.stats import (
    PairedTestResult,
    confidence_interval,
    cumulative_catches,
    holm_adjusted,
    paired_outcomes,
    paired_test,
    sign_test,
)

Z_975 = 1.959963984540054


def wilson_by_hand(k, n, z=Z_975):
    p = k / n
    denom = 1 + z**2 / n
    center = (p + z**2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
    return center - half, center + half


def upper_tail_by_hand(k, n):
    return sum(math.comb(n, j) for j in range(k, n + 1)) / 2**n


# --- catch metric -----------------------------------------------------------

# One pursuer fixed at (1, 2); the evader's x offsets are dyadic so every
# distance is exact in float32: 0.5, 0.125 (boundary), 0.0625, 0.25, 0.
EVADER_DX = [0.5, 0.125, 0.0625, 0.25, 0.0]
EXPECTED_CATCH_STEPS = [1, 2, 4]


def scripted_episode(dtype=torch.float32):
    pursuer = torch.tensor([[[1.0, 2.0]]] * len(EVADER_DX), dtype=dtype)  # [T, 1, 2]
    evader = torch.tensor([[[1.0 + dx, 2.0]] for dx in EVADER_DX], dtype=dtype)
    return pursuer, evader


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_scripted_episode_counts_boundary_as_catch(dtype):
    pursuer, evader = scripted_episode(dtype)
    catches = cumulative_catches(pursuer, evader)
    assert catches.shape == ()
    assert int(catches) == len(EXPECTED_CATCH_STEPS)


def test_scripted_episode_per_step():
    pursuer, evader = scripted_episode()
    per_step = [int(cumulative_catches(pursuer[k : k + 1], evader[k : k + 1])) for k in range(5)]
    assert per_step == [1 if k in EXPECTED_CATCH_STEPS else 0 for k in range(5)]


def test_boundary_along_y_and_negative_direction():
    pursuer = torch.tensor([[[0.0, 0.0]]])
    evader = torch.tensor([[[0.0, -0.125]]])
    assert int(cumulative_catches(pursuer, evader)) == 1
    assert int(cumulative_catches(pursuer, evader, catch_radius=0.124)) == 0


def test_evader_near_two_pursuers_counts_once_and_each_evader_counts():
    # T = 1, P = 3, E = 3: evader 0 is within range of pursuers 0 and 1,
    # evader 1 of pursuer 2 only, evader 2 of none.
    pursuer = torch.tensor([[[0.0, 0.0], [0.1, 0.0], [1.0, 1.0]]])
    evader = torch.tensor([[[0.05, 0.0], [1.0, 1.0625], [5.0, 5.0]]])
    assert int(cumulative_catches(pursuer, evader)) == 2


def test_batched_shapes_match_per_episode_loop():
    gen = torch.Generator().manual_seed(0)
    batch, T, P, E = (3, 4), 6, 3, 3
    pursuer = torch.rand(*batch, T, P, 2, generator=gen)
    evader = torch.rand(*batch, T, E, 2, generator=gen)
    catches = cumulative_catches(pursuer, evader, catch_radius=0.3)
    assert catches.shape == batch
    for i in range(batch[0]):
        for j in range(batch[1]):
            d = torch.cdist(evader[i, j].double(), pursuer[i, j].double())  # [T, E, P]
            expected = int((d.amin(dim=-1) <= 0.3).sum())
            assert int(catches[i, j]) == expected


def test_zero_evaders_gives_zero():
    pursuer = torch.zeros(2, 5, 3, 2)
    evader = torch.zeros(2, 5, 0, 2)
    assert cumulative_catches(pursuer, evader).tolist() == [0, 0]


@pytest.mark.parametrize(
    "pursuer_shape, evader_shape, name, received, expected",
    [
        ((5, 3, 3), (5, 3, 2), "pursuer_pos", "(5, 3, 3)", "[*batch, T, P, 2]"),
        ((5, 3, 2), (5, 2), "evader_pos", "(5, 2)", "[*batch, T, E, 2]"),
        ((4, 5, 3, 2), (4, 6, 3, 2), "evader_pos", "(4, 6, 3, 2)", "(4, 5, 'E', 2)"),
        ((2, 5, 3, 2), (5, 3, 2), "evader_pos", "(5, 3, 2)", "(2, 5, 'E', 2)"),
        ((5, 0, 2), (5, 3, 2), "pursuer_pos", "(5, 0, 2)", "P >= 1"),
    ],
)
def test_shape_errors_name_argument_and_shapes(pursuer_shape, evader_shape, name, received, expected):
    with pytest.raises(ValueError) as err:
        cumulative_catches(torch.zeros(pursuer_shape), torch.zeros(evader_shape))
    msg = str(err.value)
    assert msg.startswith(name)
    assert received in msg
    assert expected in msg


def test_negative_radius_rejected():
    with pytest.raises(ValueError, match="catch_radius"):
        cumulative_catches(torch.zeros(1, 1, 2), torch.zeros(1, 1, 2), catch_radius=-0.1)


# --- paired outcomes ----------------------------------------------------------

CANDIDATE = [5, 3, 2, 7, 0, 4]
CHALLENGED = [3, 3, 4, 1, 0, 6]
# Episode by episode: more, tie, fewer, more, tie, fewer.


def test_pursuer_wins_with_more_catches_ties_excluded():
    assert paired_outcomes(CANDIDATE, CHALLENGED, "pursuer") == (2, 2, 2)
    assert paired_outcomes([3, 9], [1, 2], "pursuer") == (2, 0, 0)


def test_evader_wins_with_fewer_catches():
    assert paired_outcomes([3, 9], [1, 2], "evader") == (0, 2, 0)
    assert paired_outcomes([1, 2, 2], [3, 9, 2], "evader") == (2, 0, 1)


def test_outcomes_are_python_ints_and_accept_tensors():
    out = paired_outcomes(torch.tensor([1.0, 2.0, 3.0]), np.array([0.0, 2.0, 4.0]), "pursuer")
    assert out == (1, 1, 1)
    assert all(type(x) is int for x in out)


def test_unknown_role_rejected():
    with pytest.raises(ValueError) as err:
        paired_outcomes([1], [0], "catcher")
    msg = str(err.value)
    assert "'catcher'" in msg and "pursuer" in msg and "evader" in msg


def test_mismatched_lengths_rejected():
    with pytest.raises(ValueError, match="3 and 2"):
        paired_outcomes([1, 2, 3], [1, 2], "pursuer")


# --- sign test ----------------------------------------------------------------


def test_wilson_interval_8_of_10():
    lo, hi = wilson_by_hand(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4)
    assert hi == pytest.approx(0.9433, abs=1e-4)
    res = sign_test(8, 2)
    assert res.win_rate == 0.8
    assert res.ci_low == pytest.approx(lo, rel=1e-9)
    assert res.ci_high == pytest.approx(hi, rel=1e-9)


def test_exact_upper_tail_60_of_100_rejects():
    tail = upper_tail_by_hand(60, 100)
    assert tail == pytest.approx(0.028444, abs=1e-6)
    res = sign_test(60, 40)
    assert res.p_value == pytest.approx(tail, rel=1e-9)
    assert res.rejected
    assert res.n == 100


def test_55_of_100_not_rejected():
    tail = upper_tail_by_hand(55, 100)
    res = sign_test(55, 45)
    assert res.p_value == pytest.approx(tail, rel=1e-9)
    assert res.p_value > 0.05
    assert not res.rejected


def test_losing_more_is_never_evidence():
    res = sign_test(2, 8)
    assert res.p_value == pytest.approx(upper_tail_by_hand(2, 10), rel=1e-9)
    assert not res.rejected


def test_alpha_sets_interval_level_and_decision():
    res = sign_test(60, 40, alpha=0.01)
    assert not res.rejected
    z = 2.5758293035489004  # Phi^-1(0.995)
    lo, hi = wilson_by_hand(60, 100, z=z)
    assert (res.ci_low, res.ci_high) == pytest.approx((lo, hi), rel=1e-9)


def test_holm_adjusted_p_values_by_hand():
    # sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1: 0.02, 0.03, 0.06, 0.04, then made
    # non-decreasing in that order (0.04 -> 0.06), and put back in the given order
    adjusted, rejected = holm_adjusted([0.01, 0.04, 0.03, 0.005], alpha=0.05)
    assert adjusted == pytest.approx([0.03, 0.06, 0.06, 0.02], rel=1e-12)
    assert rejected.tolist() == [True, False, False, True]
    # 0.04 rejects on its own at 0.05 but not in this family; an adjusted value of exactly alpha rejects
    assert holm_adjusted([0.025, 0.5], alpha=0.05)[1].tolist() == [True, False]
    assert holm_adjusted([0.9], alpha=0.05)[0] == pytest.approx([0.9])  # a family of one is not corrected
    assert holm_adjusted([0.6, 0.7, 0.8])[0] == pytest.approx([1.0, 1.0, 1.0])  # capped at 1
    empty, none = holm_adjusted([])
    assert empty.size == 0 and none.size == 0


@pytest.mark.parametrize("p_values, alpha, message", [
    ([0.01, 1.2], 0.05, r"p_values must lie in \[0, 1\], got \[1.2\]"),
    ([0.01, float("nan")], 0.05, r"p_values must lie in \[0, 1\], got \[nan\]"),
    ([[0.01, 0.2]], 0.05, "p_values must be 1-D"),
    ([0.01], 0.0, r"alpha must be in \(0, 1\), got 0.0"),
])
def test_holm_adjusted_refuses_bad_input(p_values, alpha, message):
    with pytest.raises(ValueError, match=message):
        holm_adjusted(p_values, alpha=alpha)


def test_no_decisive_episodes():
    res = sign_test(0, 0, ties=7)
    assert res.n == 0 and res.ties == 7
    assert res.p_value == 1.0
    assert not res.rejected
    assert math.isnan(res.win_rate)
    assert math.isnan(res.ci_low) and math.isnan(res.ci_high)


@pytest.mark.parametrize("wins, losses", [(-1, 3), (2.5, 3), (True, 3)])
def test_invalid_counts_rejected(wins, losses):
    with pytest.raises(ValueError, match="wins"):
        sign_test(wins, losses)


def test_result_is_frozen_and_to_dict():
    res = sign_test(8, 2, ties=1)
    assert isinstance(res, PairedTestResult)
    with pytest.raises(AttributeError):
        res.wins = 0
    row = res.to_dict()
    assert list(row) == [
        "wins", "losses", "ties", "n", "win_rate", "ci_low", "ci_high", "p_value", "rejected", "alpha",
        "all_episodes_win_rate", "all_episodes_ci_low", "all_episodes_ci_high", "all_episodes_p_value",
        "all_episodes_rejected",
    ]
    assert row["wins"] == 8 and row["ties"] == 1 and row["n"] == 10 and row["alpha"] == 0.05


def test_ties_as_non_wins_can_keep_a_decisive_rejection_from_standing():
    # 60 wins, 40 losses, 20 ties: 60 of 100 decisive rejects (p = 0.028), 60 of 120 does not
    res = sign_test(60, 40, ties=20)
    assert res.rejected and res.p_value == pytest.approx(upper_tail_by_hand(60, 100), rel=1e-9)
    assert res.all_episodes_win_rate == 0.5
    assert res.all_episodes_p_value == pytest.approx(upper_tail_by_hand(60, 120), rel=1e-9)
    assert res.all_episodes_p_value > 0.5 and not res.all_episodes_rejected
    lo, hi = wilson_by_hand(60, 120)
    assert (res.all_episodes_ci_low, res.all_episodes_ci_high) == pytest.approx((lo, hi), rel=1e-9)
    # without ties both rules are one test
    same = sign_test(60, 40)
    assert (same.all_episodes_win_rate, same.all_episodes_p_value) == (same.win_rate, same.p_value)


def test_all_ties_leave_a_rate_only_under_the_all_episodes_rule():
    res = sign_test(0, 0, ties=7)
    assert math.isnan(res.win_rate) and res.all_episodes_win_rate == 0.0
    assert res.all_episodes_p_value == 1.0 and not res.all_episodes_rejected
    empty = sign_test(0, 0)
    assert math.isnan(empty.all_episodes_win_rate) and empty.all_episodes_p_value == 1.0


# --- composition ---------------------------------------------------------------


def test_paired_test_pursuer_and_evader_are_mirror_images():
    # 60 episodes where the candidate has more catches, 40 fewer, 5 ties.
    cand = [2] * 60 + [0] * 40 + [1] * 5
    chal = [1] * 105
    as_pursuer = paired_test(cand, chal, "pursuer")
    assert (as_pursuer.wins, as_pursuer.losses, as_pursuer.ties) == (60, 40, 5)
    assert as_pursuer.p_value == pytest.approx(upper_tail_by_hand(60, 100), rel=1e-9)
    assert as_pursuer.rejected

    as_evader = paired_test(cand, chal, "evader")
    assert (as_evader.wins, as_evader.losses, as_evader.ties) == (40, 60, 5)
    assert as_evader.p_value == pytest.approx(upper_tail_by_hand(40, 100), rel=1e-9)
    assert not as_evader.rejected


def test_paired_test_end_to_end_from_positions():
    # Three paired episodes sharing the pursuer trajectory. Episode 0: the
    # candidate catches 3 times (scripted episode), the challenged never.
    # Episode 1: the candidate never, the challenged once (boundary step only).
    # Episode 2: neither catches, a tie.
    pursuer, evader = scripted_episode()
    far = evader + 10.0
    boundary_once = torch.cat([evader[1:2], far[1:]])
    pursuers = torch.stack([pursuer, pursuer, pursuer])
    cand = cumulative_catches(pursuers, torch.stack([evader, far, far]))
    chal = cumulative_catches(pursuers, torch.stack([far, boundary_once, far]))
    assert cand.tolist() == [3, 0, 0] and chal.tolist() == [0, 1, 0]
    res = paired_test(cand, chal, "pursuer")
    assert (res.wins, res.losses, res.ties, res.n) == (1, 1, 1, 2)
    assert res.p_value == pytest.approx(upper_tail_by_hand(1, 2))  # 3/4
    assert not res.rejected


def test_confidence_interval_is_students_t():
    low, high = confidence_interval(np.array([1.0, 2.0, 3.0, 4.0]))
    half = 3.182446305284263 * np.std([1, 2, 3, 4], ddof=1) / 2  # t_{0.975, 3} x s / sqrt(4)
    assert (low, high) == pytest.approx((2.5 - half, 2.5 + half))
    assert confidence_interval(np.array([5.0, 5.0])) == (5.0, 5.0)


@pytest.mark.parametrize("n", range(1, 501))
def test_wilson_interval_contains_its_estimate_at_the_extremes(n):
    for wins in (0, n):
        result = sign_test(wins, n - wins)
        assert 0.0 <= result.ci_low <= result.win_rate <= result.ci_high <= 1.0
    assert sign_test(0, n).ci_low == 0.0 and sign_test(n, 0).ci_high == 1.0
