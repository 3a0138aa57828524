"""Channel design: augmentation, feasibility boundaries, analysis and the paper's 3 s claim."""

import control
import numpy as np
import pytest

from codegen.design import ChannelProblem, design, design_channel
from codegen.design.analysis import gain_margins, hinf_norm, phase_margin
from codegen.design.augment import augment, map_weights, uncontrollable_modes
from codegen.design.game import solve_continuous_lqr
from codegen.errors import DesignError, InfeasibleDesignError

from conftest import modified

A2 = np.array([[0.0, 0.0], [1.0, 0.0]])
B2 = np.array([[35.0], [0.0]])


def test_paper_augmentation_is_not_stabilisable_and_names_the_mode():
    with pytest.raises(DesignError) as e:
        augment(A2, B2, "paper", channel="roll")
    msg = str(e.value)
    assert "roll" in msg and "not stabilisable" in msg
    assert "angle" in msg and "int_rate" in msg  # the mode angle - ∫rate
    Aa = np.block([[A2, np.zeros((2, 2))], [np.eye(2), np.zeros((2, 2))]])
    (lam, w), *_ = uncontrollable_modes(Aa, np.vstack([B2, np.zeros((2, 1))]))
    assert lam == 0
    np.testing.assert_allclose(w @ Aa, 0.0, atol=1e-12)  # wᵀ(A - 0 I) = 0
    assert abs(w[1] + w[2]) < 1e-12 and abs(w[1]) > 0.5  # angle and ∫rate, opposite signs


def test_paper_augmentation_spec_fails_design():
    def edit(d):
        d["control"]["augmentation"] = "paper"

    spec = modified("paper", edit)
    with pytest.raises(DesignError, match="augmentation 'paper' is not stabilisable"):
        design(spec)


def test_integral_error_augmentation_is_controllable():
    Aa, Ba, names = augment(A2, B2, "integral_error")
    assert names == ("rate", "angle_err", "int_angle_err")
    assert np.linalg.matrix_rank(control.ctrb(Aa, Ba)) == 3


def test_paper_q_folds_int_rate_weight_into_angle():
    Q4 = np.diag([7.91, 0.01, 631.85, 214.28])
    np.testing.assert_allclose(map_weights(Q4, "paper", "integral_error"), np.diag([7.91, 631.86, 214.28]))
    # the mapping is exact: x4 = T x3 reproduces x4ᵀ Q4 x4 whenever ∫rate equals the angle
    rng = np.random.default_rng(0)
    Q4 = rng.normal(size=(4, 4))
    Q4 = Q4 @ Q4.T
    x3 = rng.normal(size=3)
    x4 = np.array([x3[0], x3[1], x3[1], x3[2]])
    assert x4 @ Q4 @ x4 == pytest.approx(x3 @ map_weights(Q4, "paper", "integral_error") @ x3)


def test_default_rig_is_feasible_and_meets_the_3s_claim(default_spec):
    d = design(default_spec).require_feasible()
    for ch, c in d.channels.items():
        st = c.analysis["step"]
        assert st["settling_time_2pct"] < 3.0, ch
        assert st["final_error"] < 1e-6, ch
        assert c.rd_min < c.problem.Rd and c.ts_max > c.Ts


def test_paper_weights_are_infeasible_on_pitch_at_250hz(paper_spec):
    d = design(paper_spec)
    assert not d.feasible
    pitch = d.channels["pitch"]
    assert "saddle" in [c.name for c in pitch.game.failed]
    with pytest.raises(InfeasibleDesignError) as e:
        d.require_feasible()
    assert e.value.channel == "pitch"
    msg = str(e.value)
    assert "raise Rd" in msg and "lower Ts" in msg and "scale Q" in msg


@pytest.mark.parametrize("channel", ["roll", "pitch"])
def test_rd_min_and_ts_max_are_feasibility_boundaries(paper_spec, channel):
    c = design_channel(paper_spec, channel)
    prob, Ts = c.problem, c.Ts
    assert prob.solve(Ts, "zoh_exact", Rd=c.rd_min * 1.001).ok
    assert not prob.solve(Ts, "zoh_exact", Rd=c.rd_min * 0.999).ok
    assert prob.solve(c.ts_max * 0.999, "zoh_exact").ok
    assert not prob.solve(c.ts_max * 1.001, "zoh_exact").ok


def test_q_scale_hint_is_a_boundary(paper_spec):
    c = design_channel(paper_spec, "pitch")
    s = c.q_scale_max
    assert 0 < s < 1
    assert c.problem.solve(c.Ts, "zoh_exact", q_scale=s * 0.999).ok
    assert not c.problem.solve(c.Ts, "zoh_exact", q_scale=s * 1.001).ok


def test_continuous_rd_min_is_r_for_matched_disturbance(default_spec):
    """Continuous matched game exists iff Rd > R; the discrete one needs strictly more."""
    c = design_channel(default_spec, "roll")
    assert c.rd_min > c.problem.R
    from codegen.design.game import solve_continuous_game

    p = c.problem
    assert solve_continuous_game(p.A, p.Bu, p.Bd, p.Q, p.R, p.R * 1.001).ok
    assert not solve_continuous_game(p.A, p.Bu, p.Bd, p.Q, p.R, p.R * 0.999).ok


def test_game_guarantees_its_attenuation(default_spec):
    """Bounded-real lemma: with u = -Kx the L2 gain d → [Q½x; R½u] is below γ = √Rd."""
    for ch in ("roll", "pitch", "yaw"):
        at = design_channel(default_spec, ch).analysis["attenuation"]
        assert at["continuous"] < at["gamma"]
        assert at["discrete"] < at["gamma"]


def test_hinf_norm_of_first_order_lag():
    # G(s) = 1/(s + 2): peak at DC, 1/2
    val, w = hinf_norm(np.array([[-2.0]]), np.array([[1.0]]), np.array([[1.0]]))
    assert val == pytest.approx(0.5, rel=1e-9) and w == 0.0
    # resonant 2nd order, ζ = 0.1, ωn = 1: peak 1/(2ζ√(1-ζ²))
    z = 0.1
    A = np.array([[0.0, 1.0], [-1.0, -2 * z]])
    val, _ = hinf_norm(A, np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]))
    assert val == pytest.approx(1 / (2 * z * np.sqrt(1 - z * z)), rel=1e-6)


def test_continuous_lqr_has_classic_margins(default_spec):
    """Kalman's result: continuous LQR has PM >= 60° and infinite upward gain margin."""
    p = ChannelProblem.from_spec(default_spec, "roll")
    _, K = solve_continuous_lqr(p.A, p.Bu, p.Q, p.R)
    _, pm, *_ = control.stability_margins(control.ss(p.A, p.Bu, K, 0))
    assert pm >= 60.0
    for k in (1.0, 10.0, 1e3, 1e6):  # u = -kKx stays stable for every k >= 1/2 (the upward margin is infinite)
        assert np.linalg.eigvals(p.A - k * p.Bu @ K).real.max() < 0


@pytest.mark.parametrize("k", [0.1, 0.5, 1.0, 1.9])
def test_phase_margin_of_a_discrete_integrator_is_its_closed_form(k):
    """L(z) = k/(z - 1): |L| = 1 at ωT = 2 asin(k/2), where ∠L = -90° - ωT/2, so PM = 90° - asin(k/2)."""
    Ts = 0.01
    pm, wc = phase_margin(np.array([[1.0]]), np.array([[1.0]]), np.array([[k]]), Ts)
    assert wc * Ts == pytest.approx(2 * np.arcsin(k / 2), rel=1e-9)
    assert pm == pytest.approx(90.0 - np.degrees(np.arcsin(k / 2)), abs=1e-7)


def test_phase_margin_agrees_with_python_control_on_every_channel(default_spec):
    """The design's own sweep and python-control's ``stability_margins``, on the game and LQR loops."""
    for ch in ("roll", "pitch", "yaw"):
        c = design_channel(default_spec, ch)
        for K in (c.K, c.K_lqr):
            _, pm_ref, _, _, wgc_ref, _ = control.stability_margins(control.ss(c.A, c.Bu, K, 0, c.Ts))
            pm, wgc = phase_margin(c.A, c.Bu, K, c.Ts)
            assert pm == pytest.approx(pm_ref, abs=1e-3)
            assert wgc == pytest.approx(wgc_ref, rel=1e-4)


def test_gain_margin_matches_nyquist_point(default_spec):
    c = design_channel(default_spec, "roll")
    L = control.ss(c.A, c.Bu, c.K, 0, c.Ts)
    at_nyquist = np.real(L(-1.0))  # the loop's phase is -180° at z = -1
    assert at_nyquist < 0
    up, down = gain_margins(c.A, c.Bu, c.K)
    assert up == pytest.approx(1 / abs(at_nyquist), rel=1e-5)
    assert 0 < down < 1
    assert c.analysis["margins"]["gm_up_db"] == pytest.approx(20 * np.log10(up))


def test_euler_discretisation_is_an_approximation_that_degrades_with_ts(default_spec):
    p = ChannelProblem.from_spec(default_spec, "roll")
    diffs = []
    for Ts in (0.004, 0.04):
        ge, gz = p.solve(Ts, "euler"), p.solve(Ts, "zoh_exact")
        assert ge.ok and gz.ok
        diffs.append(np.linalg.norm(ge.K - gz.K) / np.linalg.norm(gz.K))
    assert 0 < diffs[0] < 1e-3
    assert diffs[1] > 10 * diffs[0]
    _, _, _, _, _, N = p.discrete(0.004, "euler")
    np.testing.assert_array_equal(N, 0.0)
