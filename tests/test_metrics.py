import numpy as np
import pytest

from companion.metrics import compute_metrics, ise


def test_ise_of_a_constant_and_a_ramp_by_hand():
    t = np.linspace(0.0, 2.0, 201)
    e = np.column_stack([np.full_like(t, 0.5), t, np.zeros_like(t)])
    out = ise(t, e)
    assert out[0] == pytest.approx(0.25 * 2.0, rel=1e-12)  # int 0.25 dt over 2 s
    assert out[1] == pytest.approx(8.0 / 3.0, rel=1e-4)  # int t^2 = 8/3 (trapezoid error ~ h^2)
    assert out[2] == 0.0


def test_metrics_windows_and_chattering():
    t = np.arange(0, 40.0, 0.01)
    e = np.zeros((len(t), 3))
    e[t < 30, 0] = 1.0  # error only during the transient
    e[t >= 30, 1] = 0.1
    u = np.zeros((len(t), 7))
    u[::2, 3] = 0.2  # alternating: TV = 0.2 per step
    m = compute_metrics(t, e, u, transient_s=30.0)
    assert m.max_post == pytest.approx(0.1)
    assert m.rms_post == pytest.approx(0.1)
    assert m.max_all == pytest.approx(1.0)
    assert m.ise_post_xyz[0] == 0.0
    assert m.ise_post_total == pytest.approx(0.01 * (t[-1] - 30.0), rel=1e-9)
    assert m.chattering_tv == pytest.approx(0.2 * (len(t) - 1))
    assert m.effort_peak[3] == pytest.approx(0.2)
    with pytest.raises(ValueError, match="no cycles"):
        compute_metrics(np.array([]), np.zeros((0, 3)), np.zeros((0, 7)))
