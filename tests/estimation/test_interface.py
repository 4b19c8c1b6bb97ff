"""The one contract of every estimator: ``run`` continues from the state, time only forwards."""

import dataclasses

import numpy as np
import pytest

from estimation import available, create

ESTIMATORS = sorted(available())


@pytest.fixture(scope="module")
def frames(paper_exp):
    return paper_exp.frame_batch().slice(0, 4000)  # the first 2 s


@pytest.mark.parametrize("name", ESTIMATORS)
def test_run_continues_from_the_state_or_says_why_not(name, paper_exp, frames):
    whole = create(name, paper_exp.robot).run(frames)
    est = create(name, paper_exp.robot)
    first = est.run(frames.slice(0, 1500))
    assert est.last_time_s == frames.t[1499]
    if name == "smoother":  # an acausal batch: from a fresh state only
        with pytest.raises(ValueError, match=r"acausal.*reset\(\)"):
            est.run(frames.slice(1500))
        est.reset()
        assert est.last_time_s == -np.inf
        return
    second = est.run(frames.slice(1500))
    # as repeated update: equal but for the rounding of the vectorised blocks' boundaries
    np.testing.assert_allclose(np.r_[first.deflection, second.deflection], whole.deflection,
                               rtol=0, atol=1e-15)
    # after a reset, the same recording from its start
    est.reset()
    np.testing.assert_array_equal(est.run(frames).deflection, whole.deflection)


@pytest.mark.parametrize("name", ESTIMATORS)
def test_time_runs_forward_only(name, paper_exp, frames):
    t = frames.t.copy()
    t[700] = t[698]  # frame 700 is not after frame 699: no batch holds it
    with pytest.raises(ValueError, match="frame 700 at .* not after frame 699"):
        dataclasses.replace(frames, t=t)
    est = create(name, paper_exp.robot)
    for k in range(10):
        est.update(frames.frame(100 + k))
    with pytest.raises(ValueError, match="frame 0 .* not after the state's last frame"):
        est.run(frames.slice(0, 50))  # earlier than the state: refused, not mixed in
    # streaming: an earlier frame is answered with the last estimate, flagged and counted
    answer = est.update(frames.frame(5))
    assert not answer.valid.any() and np.all(np.isfinite(answer.deflection))
    assert est.diagnostics["rejected_frames"] == 1
