"""Helpers of ``physalpaca-train switch``: alarm counting and the breakdown by speed."""

import numpy as np

from physalpaca_train import switch


def test_false_alarms_count_onsets_not_steps():
    d = np.zeros((2, 500), dtype=bool)
    d[0, 10:14] = True  # one alarm lasting 4 steps
    d[1, 0] = True  # an alarm at the very first step
    d[1, 100] = True
    assert switch.false_alarms_per_1000(d) == 1000 * 3 / 1000


def test_breakdown_by_speed_puts_each_alarm_in_its_band():
    N, T = 3, 100
    states = np.zeros((N, T + 1, 4))
    states[:, :, 3] = np.where(np.arange(T + 1) < 50, 1.0, 9.0)  # slow, then fast
    detected = np.zeros((N, T), dtype=bool)
    detected[:, 70:72] = True  # one onset per rollout, while fast
    pred_mean = np.diff(states, axis=1) + 2.0  # an error of 2 where the predictive variance is 4 or 1
    pred_var = np.where(np.arange(T)[None, :, None] < 50, 4.0, 1.0) * np.ones((N, T, 4))
    by = switch.false_alarms_by_speed({"detected": detected, "pred_mean": pred_mean, "pred_var": pred_var}, states)
    assert by["0–2"][0] == 0.5 and by["≥ 8"][0] == 0.5
    assert by["0–2"][1] == 0.0 and by["≥ 8"][1] == 1000 * 3 / 150
    assert by["0–2"][2] == 1.0 and by["≥ 8"][2] == 4.0
    assert by["2–4"][0] == 0.0 and np.isnan(by["2–4"][1])
