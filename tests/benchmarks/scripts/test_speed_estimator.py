"""The speed script's measurements run what they say they time (no timing is asserted)."""

from flexsag.benchmarks.scripts.speed_estimator import bridge_frame_us


def test_the_bridge_timing_streams_through_a_bridged_outage():
    """``--bridge`` times frames that really bridge an outage: one, on link 2."""
    median_us, max_us, bridged = bridge_frame_us(rounds=1)
    assert bridged == 1 and 0 < median_us <= max_us
