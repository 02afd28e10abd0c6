"""The lift-sequencing policies: which axes are commanded lifted in the ticks before a switching time."""
import numpy as np
import pytest

from amrd.control.lift_sequence import POLICIES, lead_time, pitch_commands

T_P = 0.15
T_K = 3.0
NOW = np.array([False, True, True, False, False])  # lift{2,3} in force
NEXT = np.array([False, False, True, True, False])  # lift{3,4} from t_k


def cmd(t, policy, nxt=NEXT):
    return pitch_commands(NOW, nxt, t, T_K, T_P, policy)


@pytest.mark.parametrize("policy", POLICIES)
def test_every_policy_keeps_the_mode_in_force_outside_its_lead(policy):
    np.testing.assert_array_equal(cmd(T_K - T_P - 0.01, policy), NOW)
    np.testing.assert_array_equal(cmd(T_K - 0.01, policy, nxt=None), NOW)  # next mode not selected yet
    np.testing.assert_array_equal(cmd(T_K - 0.01, policy, nxt=NOW), NOW)  # no change at t_k


def test_at_switch_moves_nothing_before_t_k():
    np.testing.assert_array_equal(cmd(T_K - 0.01, "at_switch"), NOW)


def test_centred_commands_the_next_mode_half_a_transition_before_t_k():
    assert lead_time("centred", T_P) == pytest.approx(T_P / 2)
    np.testing.assert_array_equal(cmd(T_K - T_P / 2 - 0.005, "centred"), NOW)
    np.testing.assert_array_equal(cmd(T_K - T_P / 2, "centred"), NEXT)
    np.testing.assert_array_equal(cmd(T_K - 0.01, "centred"), NEXT)


def test_ground_early_lowers_only_the_axes_grounded_next():
    c = cmd(T_K - T_P, "ground_early")
    np.testing.assert_array_equal(c, [False, False, True, False, False])  # axis 2 lowers, axis 4 waits


def test_lift_early_lifts_only_the_axes_lifted_next():
    c = cmd(T_K - 0.1, "lift_early")
    np.testing.assert_array_equal(c, [False, True, True, True, False])  # axis 4 lifts, axis 2 stays up


def test_early_commands_the_next_mode_a_full_transition_before_t_k():
    np.testing.assert_array_equal(cmd(T_K - T_P, "early"), NEXT)


def test_the_result_is_a_new_array():
    c = cmd(T_K - 1.0, "centred")
    c[:] = True
    assert not NOW.all()


def test_bad_policy_or_shapes_are_named():
    with pytest.raises(ValueError, match="lift sequence policy: got 'late'"):
        cmd(T_K - 0.01, "late")
    with pytest.raises(ValueError, match="lifted_next"):
        cmd(T_K - 0.01, "centred", nxt=np.zeros(4, dtype=bool))
