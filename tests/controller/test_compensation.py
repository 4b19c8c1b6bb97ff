import math
import warnings

import numpy as np
import pytest

from controller.compensation import (
    CompensationController,
    CompensationParams,
    ResonanceWarning,
    check_cutoff,
    lowest_resonance_hz,
)
from estimation.interface import Estimate
from sensors.plant.mechanics import paper_mechanics

DT = 1e-3
RATE = math.radians(2.0)


def estimate(t, deflection, std=None, valid=None):
    deflection = np.asarray(deflection, dtype=float)
    return Estimate(t, np.zeros(3), deflection, None if std is None else np.asarray(std, float),
                    np.ones(3, bool) if valid is None else np.asarray(valid, bool))


def run(controller, seconds, make_estimate, q_desired=None, t0=0.0):
    q_desired = np.zeros(3) if q_desired is None else q_desired
    out = []
    for k in range(int(round(seconds / DT))):
        t = t0 + k * DT
        out.append(controller.update(t, q_desired, make_estimate(t)))
    return out


def test_reference_is_desired_minus_deflection_after_the_ramp():
    c = CompensationController(3)
    c.enable(0.0)
    dq = [0.004, -0.006, 0.002]
    out = run(c, 4.0, lambda t: estimate(t, dq), q_desired=np.array([1.0, -1.0, 0.5]))
    np.testing.assert_allclose(out[-1].q_ref, np.array([1.0, -1.0, 0.5]) - dq, atol=1e-12)
    assert out[-1].level == 1.0


def test_clamp_and_slew_limit_hold_at_every_step():
    params = CompensationParams(max_correction_rad=math.radians(1.0), max_rate_rad_s=RATE, ramp_s=0.5)
    c = CompensationController(3, params)
    c.enable(0.0)
    out = run(c, 3.0, lambda t: estimate(t, [0.5, -0.5, 0.01 * (t > 1.0)]))
    corrections = np.array([o.correction for o in out])
    assert np.abs(corrections).max() <= math.radians(1.0) + 1e-15
    assert np.abs(np.diff(corrections, axis=0)).max() <= RATE * DT + 1e-15
    np.testing.assert_allclose(corrections[-1], [math.radians(1.0), -math.radians(1.0), 0.01])


def test_disable_ramps_out_smoothly():
    c = CompensationController(3, CompensationParams(ramp_s=1.0, max_rate_rad_s=1.0))
    c.enable(0.0)
    run(c, 1.5, lambda t: estimate(t, [0.01, 0.01, 0.01]))
    c.disable(1.5)
    out = run(c, 1.5, lambda t: estimate(t, [0.01, 0.01, 0.01]), t0=1.5)
    levels = np.array([o.level for o in out])
    assert np.all(np.diff(levels) <= 1e-15) and levels[-1] == 0.0
    np.testing.assert_allclose(out[-1].correction, 0.0, atol=1e-15)


@pytest.mark.parametrize("fault", ["nan", "invalid", "uncertain", "silent"])
def test_fault_freezes_that_joint_and_flags_it(fault):
    c = CompensationController(3, CompensationParams(max_std_rad=0.01))
    c.enable(0.0)
    run(c, 3.0, lambda t: estimate(t, [0.003, 0.004, 0.005], std=[1e-3] * 3))

    def faulty(t):
        dq, std, valid = [0.003, 0.004, 0.05], [1e-3] * 3, [True, True, True]
        if fault == "nan":
            dq[2] = math.nan
        elif fault == "invalid":
            valid[2] = False
        elif fault == "uncertain":
            std[2] = 0.1
        else:
            return None
        return estimate(t, dq, std, valid)

    out = run(c, 1.0, faulty, t0=3.0)
    assert out[-1].frozen[2] and (fault == "silent" or not out[-1].frozen[:2].any())
    assert out[-1].correction[2] == pytest.approx(0.005)  # the last good correction, held
    assert np.isfinite(out[-1].q_ref).all()
    assert c.freeze_count[2] >= 1000


def test_warns_when_the_cutoff_is_above_the_lowest_resonance():
    from estimation.robot import paper_rig

    robot = paper_rig(paper_mechanics().to_recording())
    f1 = lowest_resonance_hz(robot)
    assert 1.0 < f1 < 3.0
    with pytest.warns(ResonanceWarning, match="not below"):
        CompensationController(3, cutoff_hz=2 * f1, lowest_resonance_hz=f1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_cutoff(0.1, f1)
        check_cutoff(0.02, f1, damping_ratio=0.015)
        check_cutoff(0.1, f1, damping_ratio=0.015, stages=2)
    with pytest.warns(ResonanceWarning, match="twice its damping ratio"):
        check_cutoff(0.1, f1, damping_ratio=0.015)
    assert lowest_resonance_hz(paper_rig()) is None
