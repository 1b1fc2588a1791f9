"""The recovered / excursion_ratio metric of issue 11 (ppgeneric.recovery), on hand-made results."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ppgeneric.recovery import evaluation_mask, recovery


def _result(err, dt=0.01, divergence=None, names=("a", "b")):
    err = np.asarray(err, dtype=float)
    return SimpleNamespace(t=np.arange(len(err)) * dt, error=err, joint_names=list(names), divergence=divergence)


def test_mask_excludes_before_T_d_and_one_T_d_after_each_fault():
    t = np.arange(0, 10, 0.5)
    m = evaluation_mask(t, [4.0], 2.0)
    assert not m[t < 2.0].any()
    assert not m[(t >= 4.0) & (t < 6.0)].any()
    assert m[(t >= 2.0) & (t < 4.0)].all() and m[t >= 6.0].all()


def test_excursion_inside_the_excluded_window_does_not_count():
    K = 1000  # 10 s at 10 ms
    err = np.zeros((K, 2))
    err[:, 0] = 0.05
    err[450:550, 1] = 3.0  # a big excursion in [4.5, 5.5), inside [4, 6)
    rec = recovery(_result(err), [4.0], 2.0, 0.1)
    assert rec.recovered and rec.excursion_ratio == pytest.approx(0.5)
    assert rec.worst_joint == "a"
    late = err.copy()
    late[700, 1] = 0.3  # at 7 s: outside the window, 3 x the envelope
    rec = recovery(_result(late), [4.0], 2.0, 0.1)
    assert not rec.recovered and rec.excursion_ratio == pytest.approx(3.0)
    assert rec.worst_joint == "b" and rec.worst_time == pytest.approx(7.0)


def test_dead_joints_are_left_out_by_name_or_index():
    err = np.zeros((500, 2))
    err[:, 1] = 5.0
    assert not recovery(_result(err), [], 1.0, 0.1).recovered
    assert recovery(_result(err), [], 1.0, 0.1, dead_joints=["b"]).recovered
    assert recovery(_result(err), [], 1.0, 0.1, dead_joints=[1]).recovered
    with pytest.raises(ValueError, match="not a joint"):
        recovery(_result(err), [], 1.0, 0.1, dead_joints=["c"])


def test_envelope_per_joint_and_per_sample():
    err = np.full((300, 2), 0.1)
    assert recovery(_result(err), [], 1.0, [0.2, 0.05]).excursion_ratio == pytest.approx(2.0)
    env = np.full((300, 2), 0.2)
    env[250:, 0] = 0.08
    rec = recovery(_result(err), [], 1.0, env)
    assert rec.excursion_ratio == pytest.approx(1.25) and rec.worst_time == pytest.approx(2.5)
    with pytest.raises(ValueError, match="shape"):
        recovery(_result(err), [], 1.0, np.ones((3, 2)))
    with pytest.raises(ValueError, match="> 0"):
        recovery(_result(err), [], 1.0, 0.0)


def test_on_the_envelope_counts_as_recovered_beyond_it_not():
    err = np.full((300, 1), 0.1)
    assert recovery(_result(err, names=["a"]), [], 1.0, 0.1).recovered
    assert not recovery(_result(err * 1.001, names=["a"]), [], 1.0, 0.1).recovered


def test_a_diverged_or_nan_run_is_not_recovered():
    err = np.zeros((300, 2))
    rec = recovery(_result(err, divergence="runaway"), [], 1.0, 0.1)
    assert rec.diverged and not rec.recovered and rec.excursion_ratio == np.inf
    err[200, 0] = np.nan
    rec = recovery(_result(err), [], 1.0, 0.1)
    assert rec.diverged and not rec.recovered


def test_no_sample_to_evaluate_is_recovered_with_ratio_zero():
    rec = recovery(_result(np.ones((100, 2))), [], 5.0, 0.1)  # run shorter than T_d
    assert rec.recovered and rec.samples == 0 and rec.excursion_ratio == 0.0


def test_first_off_track_is_the_first_sample_past_the_threshold_from_the_start_on():
    from ppgeneric.recovery import OFF_TRACK, first_off_track

    t = np.arange(0.0, 2.0, 1e-3)
    e = np.zeros((len(t), 2))
    e[:, 1] = np.where(t < 0.5, 0.3, -0.2 * (t - 1.0))  # off track before the start (ignored), then a ramp through -0.1 at 1.5 s
    assert OFF_TRACK == 0.1
    assert abs(first_off_track(t, e, 1, 0.6) - 1.5) <= 1.5e-3
    assert first_off_track(t, e, 1, 0.0) == 0.0
    assert np.isnan(first_off_track(t, e, 0, 0.0))
