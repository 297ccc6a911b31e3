"""Event-triggered sending (cosim/control/trigger.py): threshold 0 is the periodic loop bit for bit, a threshold
nothing reaches sends exactly when the plant's plan runs out, the plant's report (PLANT_STATE.plan_first) is what
the controller decides on, under loss too, and the drift is the stated norm."""
from __future__ import annotations

import numpy as np
import pytest

from channel.framing import FrameCodec
from cosim.config import ConfigError, resolve
from cosim.control.trigger import EventTrigger
from cosim.loop import run


def cfg_of(**over):
    return resolve("paper", overrides={"plant.model": "exact", "sim.periods": 40, **over})


def same(a, b):
    assert a.error_sq == b.error_sq and a.periods == b.periods
    assert all(np.array_equal(p, q) for p, q in zip(a.theta, b.theta))
    assert all(np.array_equal(p, q) for p, q in zip(a.theta_hat, b.theta_hat))
    assert all(np.array_equal(p, q) for p, q in zip(a.x, b.x))


@pytest.mark.parametrize("H, it", [(1, 10), (4, 50)])
def test_threshold_zero_is_the_periodic_loop(H, it):
    periodic = run(cfg_of(**{"control.horizon": H, "control.iterations": it}))
    event = run(cfg_of(**{"control.horizon": H, "control.iterations": it, "channel.trigger": "event",
                          "channel.trigger_threshold": 0.0}))
    same(event, periodic)
    assert event.extra["trigger"]["periods_sent"] == 40


def test_a_threshold_nothing_reaches_sends_when_the_plan_runs_out():
    r = run(cfg_of(**{"control.horizon": 4, "control.iterations": 50, "channel.trigger": "event",
                      "channel.trigger_threshold": 1e9}))
    sent = r.extra["period_columns"]["sent"]
    assert [k for k, s in enumerate(sent) if s] == list(range(0, 40, 4))
    assert r.plan_source == [(k - k % 4, k % 4) for k in range(40)]
    ch = r.extra["channel"]
    cols = r.extra["period_columns"]
    assert ch["frames"]["balanced"] and ch["frames"]["sent"] >= 10
    assert all((b == 0) == (not s) for b, s in zip(cols["frame_bytes"], sent))   # nothing on the wire when held
    statuses = cols["status"]
    assert all((st == "not_sent") == (not s) for st, s in zip(statuses, sent))
    assert ch["dropout_periods"] == 0                  # not sending on purpose is no dropout
    assert r.extra["trigger"]["by_reason"] == {"plant's plan unknown": 1, "plan run out": 9, "held": 30}


def test_under_loss_the_controller_follows_the_plants_report():
    """A run-out plan that is lost leaves the plant on the dropout rule for that period only: its next state
    reports the old plan, which has run out, so the controller sends again."""
    r = run(cfg_of(**{"control.horizon": 3, "control.iterations": 50, "channel.trigger": "event",
                      "channel.trigger_threshold": 1e9, "channel.loss": 0.4, "sim.seed": 3}))
    cols = r.extra["period_columns"]
    lost = [k for k, st in enumerate(cols["status"]) if st not in ("applied", "not_sent")]
    assert lost, "seed 3 at loss 0.4 loses some plans"
    for k, src in enumerate(r.plan_source):
        if src is None:                                # the dropout rule: the plan sent then was lost
            assert k in lost and cols["sent"][k]
    for k in lost:
        if k + 1 < 40 and r.plan_source[k] is None:
            assert cols["sent"][k + 1], k              # the old plan has run out: sent again


def test_the_drift_is_the_relative_forced_output_difference_over_the_horizon():
    rng = np.random.default_rng(0)
    R = rng.normal(size=(6, 4))                        # H = 2 periods of N = 3 rows, n = 2 coefficients
    tr = EventTrigger(R, np.eye(2), horizon=2, threshold=0.3)
    old = rng.normal(size=(2, 2))
    tr.remember(5, old)
    new = rng.normal(size=(2, 2))
    cont = np.array([old[1], old[1]])                  # period 6: entry 1; period 7: hold of it
    assert np.array_equal(tr.continuation(6, 5), cont)
    want = np.linalg.norm(R @ (new - cont).ravel()) / np.linalg.norm(R @ new.ravel())
    assert tr.decide(6, new, 5) == (want > 0.3) and tr.last_delta == pytest.approx(want, rel=1e-15)
    assert tr.decide(7, new, 5) and tr.last_reason == "plan run out"
    assert tr.decide(6, new, None) and tr.decide(6, new, 4) and tr.last_reason == "plant's plan unknown"
    zero = EventTrigger(R, np.zeros((2, 2)), horizon=2, threshold=0.3)
    zero.remember(5, old)
    assert np.array_equal(zero.continuation(6, 5), np.array([old[1], [0.0, 0.0]]))


def test_the_plant_reports_its_plan_in_plant_state_and_the_periodic_frame_is_unchanged():
    codec = FrameCodec()
    plain = codec.state_frame(3, np.array([0.5, -1.0]))
    assert FrameCodec().parse(plain).plan_first is None
    reporting = FrameCodec().state_frame(3, np.array([0.5, -1.0]), plan_first=2)
    assert FrameCodec().parse(reporting).plan_first == 2 and len(reporting) == len(plain) + 1
    assert FrameCodec().state_frame(3, np.array([0.5, -1.0])) == plain


def test_bad_trigger_settings_are_refused():
    with pytest.raises(ConfigError, match="channel.trigger"):
        cfg_of(**{"channel.trigger": "sometimes"})
    with pytest.raises(ConfigError, match="trigger_threshold"):
        cfg_of(**{"channel.trigger_threshold": -1})
