"""Recall@r, mean error and steps-to-recover on known inputs."""

from __future__ import annotations

import numpy as np
import pytest

from mesh_mcl_ros.errors import InputError
from mesh_mcl_ros.metrics import (position_errors, recall_and_error, recall_key,
                                  steps_to_recover, summarize_errors)


def test_recall_and_error_on_known_errors():
    truth = np.zeros((5, 3))
    est = np.array([[0.3, 0.0, 0.0],     # 0.3
                    [0.0, 0.8, 0.0],     # 0.8
                    [1.2, 1.6, 0.0],     # 2.0 (on the radius: counts)
                    [0.0, 0.0, 3.0],     # 3.0, vertical: a wrong storey counts in 3-D
                    [6.0, 8.0, 0.0]])    # 10.0
    out = recall_and_error(est, truth)
    assert list(out) == ['recall@4', 'recall@2', 'recall@1', 'recall@0.5', 'mean_error_m']
    assert out['recall@4'] == pytest.approx(0.8)
    assert out['recall@2'] == pytest.approx(0.6)
    assert out['recall@1'] == pytest.approx(0.4)
    assert out['recall@0.5'] == pytest.approx(0.2)
    assert out['mean_error_m'] == pytest.approx((0.3 + 0.8 + 2.0 + 3.0 + 10.0) / 5)


def test_poses_and_custom_radii():
    truth = np.array([[0.0, 0.0, 0.0, 0, 0, 0, 1], [1.0, 1.0, 1.0, 0, 0, 0, 1]])
    est = truth.copy()
    est[1, :3] += [0.0, 0.0, 0.25]
    np.testing.assert_allclose(position_errors(est, truth), [0.0, 0.25])
    out = summarize_errors([0.0, 0.25], radii_m=[0.1])
    assert out == {'recall@0.1': 0.5, 'mean_error_m': 0.125}
    assert recall_key(4.0) == 'recall@4' and recall_key(0.5) == 'recall@0.5'


def test_metrics_reject_bad_input():
    with pytest.raises(InputError):
        position_errors(np.zeros((3, 3)), np.zeros((4, 3)))
    with pytest.raises(InputError):
        summarize_errors([])
    with pytest.raises(InputError):
        summarize_errors([1.0, np.nan])


def test_steps_to_recover():
    assert steps_to_recover([9.0, 5.0, 0.8, 1.5, 0.9, 0.2]) == 5   # the dip at step 3 relapsed
    assert steps_to_recover([0.5, 0.2]) == 1
    assert steps_to_recover([9.0, 0.5, 2.0]) is None
    assert steps_to_recover([9.0, 2.5, 1.9], radius_m=2.0) == 3
    assert steps_to_recover([]) is None


def test_yaw_errors_wrap_and_summarize():
    from mesh_mcl_ros.metrics import summarize_yaw, yaw_errors_deg

    e = yaw_errors_deg(np.array([3.1, 0.0, np.pi / 2]), np.array([-3.1, 2 * np.pi, -np.pi / 2]))
    np.testing.assert_allclose(e, [np.degrees(2 * np.pi - 6.2), 0.0, 180.0], atol=1e-9)
    s = summarize_yaw(np.arange(11.0))
    assert s == {'median_yaw_error_deg': 5.0, 'p90_yaw_error_deg': 9.0}
    assert summarize_yaw([]) == {'median_yaw_error_deg': None, 'p90_yaw_error_deg': None}
