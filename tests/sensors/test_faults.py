"""Faults on a recorded batch (``sensors.faults.imu_outage``); the source faults are checked
through the loop (``tests/controller/test_loop_safety.py``)."""

import numpy as np
import pytest

from flexsag.sensors.faults import imu_outage


def test_an_imu_outage_blanks_one_link_in_its_window_only(paper_exp):
    fb = paper_exp.frame_batch().slice(0, 2000)
    start, stop = fb.t[500], fb.t[700]
    out = imu_outage(fb, 2, start, stop)
    hit = (fb.t >= start) & (fb.t < stop)
    assert hit.sum() == 200
    for name in ("gyro", "acc"):
        holed, original = getattr(out, name), getattr(fb, name)
        assert np.isnan(holed[hit, 1]).all() and np.isfinite(original).all()
        np.testing.assert_array_equal(np.delete(holed, 1, axis=1), np.delete(original, 1, axis=1))
        np.testing.assert_array_equal(holed[~hit], original[~hit])
    assert out.valid.all() and out.q is fb.q


@pytest.mark.parametrize("link, start, stop, message", [(0, 1.0, 2.0, "link"), (4, 1.0, 2.0, "link"),
                                                        (2, 2.0, 1.0, "stop_s")])
def test_an_imu_outage_names_what_is_wrong(paper_exp, link, start, stop, message):
    with pytest.raises(ValueError, match=message):
        imu_outage(paper_exp.frame_batch().slice(0, 10), link, start, stop)
