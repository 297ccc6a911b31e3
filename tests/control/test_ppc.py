"""Sparse packetized predictive control (cosim/control/ppc.py, the plan buffer of cosim/plant/actuator.py, plans on
the wire as SPARSE_PLAN): the plan's prediction is the plant's, a lost packet's periods play the buffered plan's
next entries, a plan crosses the codec and the frames intact, and a forged plan is refused before decode."""
from __future__ import annotations

import numpy as np
import pytest

from channel.codec import CodecConfig, decode, encode, header_error
from channel.framing import FrameCodec
from channel.receive import Expected, Receiver
from cosim.config import ConfigError, resolve
from cosim.control.controller import Controller
from cosim.control.ppc import predicted_states, stacked_maps
from cosim.loop import LoopProcess, Result, drive_alone, finish, prepare, run
from cosim.model.basis import real_coordinates
from cosim.network.ideal import ScriptedLossChannel as ScriptedLoss

N_PERIODS = 20


def exact(H: int, **over):
    return resolve("paper", overrides={"plant.model": "exact", "control.horizon": H, "sim.periods": N_PERIODS,
                                       "sim.steps_per_period": 40, "channel.enabled": False, **over})


def simulate(cfg, x0: np.ndarray, u) -> tuple[np.ndarray, np.ndarray]:
    """(y at the knots, x at the period's end) of the continuous plant (A, b, c, d of ``cfg``) under the DAC
    output ``u``, segment by segment by the matrix exponential of [[A, b, 0], [0, 0, 1], [0, 0, 0]]·τ (u' = slope):
    independent of the period maps (``cosim.model.lti``) that the controller and the exact path share."""
    from scipy.linalg import expm
    A, b = np.array(cfg["plant.A"], float), np.array(cfg["plant.b"], float)
    c, d = np.array(cfg["plant.c"], float), float(cfg["plant.d"])
    n, tau = A.shape[0], u.dac.step
    M = np.zeros((n + 2, n + 2))
    M[:n, :n], M[:n, n], M[n, n + 1] = A, b, 1.0
    E = expm(M * tau)
    x, ys = np.asarray(x0, float), []
    for v, sl in zip(u.values, u.slopes):
        ys.append(c @ x + d * v)
        x = (E @ np.r_[x, v, sl])[:n]
    ys.append(c @ x + d * (u.values[-1] + u.slopes[-1] * tau))
    return np.array(ys), x


def real_model(setup):
    """The controller's model in real cos/sin coordinates (as ``Controller`` builds it)."""
    from dataclasses import replace
    from cosim.model.lti import PeriodModel
    dac = setup.dac
    return PeriodModel.shared(setup.model.plant, replace(dac, basis=replace(dac.basis, kind="real")))


@pytest.mark.parametrize("kind", ["complex", "real"])
def test_the_plans_predicted_states_are_the_continuous_plants(kind):
    """Every entry of a plan played in turn on the continuous plant (``simulate``) reaches the states the plan
    predicted (1e-10 relative), and the plan's sampled outputs are F x + R Θ."""
    from cosim.plant.interface import DacOutput
    cfg = exact(4, **{"basis.kind": kind})
    setup = prepare(cfg)
    setup.plant.close()
    ctrl = Controller(setup.model, setup.settings, setup.reference, 0)
    x0 = np.array([0.4, -0.3])
    plan = ctrl.plan(5, x0)
    assert plan.shape == (4, cfg.n_coeffs)
    rows = np.array([real_coordinates(p, kind) for p in plan])
    real = real_model(setup)
    A, Gm = np.asarray(real.A_T), np.asarray(real.Gamma_T)
    want = predicted_states(A, Gm, x0, rows)
    got, x = [x0], x0
    for theta in rows:
        _, x = simulate(cfg, x, DacOutput.of(setup.dac, theta))
        got.append(x)
    assert np.max(np.abs(np.array(got) - want)) <= 1e-10 * max(1.0, float(np.abs(want).max()))
    times = ctrl.times
    R, F = stacked_maps(real.G(times), real.H(times), A, Gm, 4)
    y = np.concatenate([real.H(times) @ want[j] + real.G(times) @ rows[j] for j in range(4)])
    assert np.allclose(F @ x0 + R @ rows.ravel(), y, rtol=0, atol=1e-10 * max(1.0, np.abs(y).max()))


def run_with(cfg, channel):
    setup = prepare(cfg)
    result = Result(config=cfg, keep="traces")
    proc = LoopProcess(cfg, setup, channel, result)
    try:
        drive_alone(proc.periods())
    finally:
        setup.plant.close()
    return finish(proc, 0.0), setup


def test_lost_packets_play_the_buffered_plans_next_entries_and_the_trace_is_the_exact_path():
    """Packets 10–12 lost: periods 10, 11, 12 play entries 1, 2, 3 of packet 9's plan, and the plant's output
    there is the continuous plant's under those entries (``simulate``); period 13 takes its own plan."""
    cfg = exact(4, **{"control.method": "l2"})
    res, setup = run_with(cfg, ScriptedLoss(cfg["sim.period"], {10, 11, 12}))
    assert res.periods == N_PERIODS and res.verdict in ("ok", "poor")
    assert res.plan_source[9:14] == [(9, 0), (9, 1), (9, 2), (9, 3), (13, 0)]
    # the plan of period 9 as the controller made it (θ[9] is its first entry)
    ctrl = Controller(setup.model, setup.settings, setup.reference, cfg["sim.seed"])
    plans = [ctrl.plan(k, res.x[k]) for k in range(10)]
    assert np.array_equal(plans[9][0], res.theta[9])
    from cosim.plant.interface import DacOutput
    for k, entry in ((10, 1), (11, 2), (12, 3)):
        assert np.array_equal(res.theta_hat[k], plans[9][entry])
        y, _ = simulate(cfg, res.x[k], DacOutput.of(setup.dac, real_coordinates(plans[9][entry], cfg["basis.kind"])))
        assert np.max(np.abs(res.traces[k].y - y)) <= 1e-10 * max(1.0, np.abs(y).max()), k
    s = res.summary()["plan"]
    assert s["periods_on_buffered_plan"] == 3 and s["periods_plan_exhausted"] == 0


def test_a_plan_runs_out_then_the_dropout_rule_plays():
    cfg = exact(2, **{"control.method": "l2", "channel.dropout": "zero"})
    res, _ = run_with(cfg, ScriptedLoss(cfg["sim.period"], {10, 11, 12}))
    assert res.plan_source[9:14] == [(9, 0), (9, 1), None, None, (13, 0)]
    assert not np.any(res.theta_hat[11]) and not np.any(res.theta_hat[12])
    cols = res.extra["period_columns"]
    assert cols["plan_first"][9:14] == [9, 9, None, None, 13] and cols["plan_entry"][9:14] == [0, 1, None, None, 0]
    assert f"plans               H = 2: {N_PERIODS - 3} periods on their own plan, 1 on a buffered plan's entry (1: 1), " \
        "2 on channel.dropout (plan run out)" in res.extra["report_lines"]


def test_horizon_one_is_todays_loop_and_plans_cross_the_network_channel():
    base = {"plant.model": "exact", "sim.periods": 30, "channel.enabled": True, "channel.loss": 0.2}
    one, default = run(resolve("paper", overrides={**base, "control.horizon": 1})), run(resolve("paper", overrides=base))
    assert one.error_sq == default.error_sq and all(np.array_equal(a, b) for a, b in zip(one.theta, default.theta))
    assert not one.plan_source
    res = run(resolve("paper", overrides={**base, "control.horizon": 3, "control.iterations": 50}))
    ch = res.extra["channel"]
    assert ch["frames"]["balanced"] and res.periods == 30
    lost = {p for p, st in enumerate(res.extra["period_columns"]["status"]) if st != "applied"}
    assert lost, "the 0.2 loss lost some plans"
    for k, src in enumerate(res.plan_source):       # a period without its own plan played an older one, or the rule
        assert (src == (k, 0)) == (k not in lost)


def codec_plans(kind: str, rng, H=3, N=11):
    if kind == "real":
        return rng.normal(size=(H, N)) * (rng.random((H, N)) < 0.4)
    M = N // 2
    half = (rng.normal(size=(H, M + 1)) + 1j * rng.normal(size=(H, M + 1))) * (rng.random((H, M + 1)) < 0.5)
    half[:, 0] = half[:, 0].real
    half[1, 0] = 0.7                                 # an m = 0 entry inside the plan, not at its start
    return np.concatenate([np.conj(half[:, :0:-1]), half], axis=1)


@pytest.mark.parametrize("kind", ["real", "complex"])
@pytest.mark.parametrize("cfg", [CodecConfig(), CodecConfig(value_coding="uniform", value_bits=10),
                                 CodecConfig(index_coding="enumerative"), CodecConfig(budget_bits=150)])
def test_a_plan_crosses_the_codec_and_the_frames(kind, cfg):
    rng = np.random.default_rng(7)
    for _ in range(5):
        plan = codec_plans(kind, rng)
        packet = encode(plan, kind, cfg)
        assert packet.horizon == 3 and header_error(packet, 11, kind, cfg, 3) is None
        got = decode(packet)
        want = plan.copy()
        want.ravel()[list(packet.dropped)] = 0                  # what the budget dropped, and only that
        tol = 1e-6 if cfg.value_coding == "float32" else np.abs(plan).max() / (2 ** (cfg.value_bits - 1) - 1)
        assert got.shape == plan.shape and np.max(np.abs(got - want)) <= tol
        frames = FrameCodec().control_frames(4, packet)
        rx = Receiver(Expected("SPARSE_CONTROL", (1, 1), 11, kind, cfg, horizon=3))
        rx.begin(4)
        outs = [rx.feed(f) for f in frames]
        assert outs[-1].kind == "complete" and np.array_equal(outs[-1].value, got)


def test_a_one_period_packet_is_sparse_control_and_a_plan_is_sparse_plan():
    theta = codec_plans("complex", np.random.default_rng(1))[0]
    one = FrameCodec().control_frames(2, encode(theta, "complex", CodecConfig()))
    plan = FrameCodec().control_frames(2, encode(np.array([theta, theta]), "complex", CodecConfig()))
    assert FrameCodec().parse(one[0]).message == "SPARSE_CONTROL" and FrameCodec().parse(plan[0]).message == "SPARSE_PLAN"


def forged_plan(H: int, k: int, n_support: int | None = None) -> bytes:
    plan = codec_plans("complex", np.random.default_rng(3), H=H)
    packet = encode(plan, "complex", CodecConfig())
    if n_support is not None:
        from channel.codec import EncodedPacket
        packet = EncodedPacket(packet.n_coeffs, packet.basis, packet.index_coding, packet.value_coding,
                               packet.value_bits, packet.scale, n_support, packet.data, packet.data_bits,
                               horizon=packet.horizon)
    return FrameCodec().control_frames(k, packet)[0]


@pytest.mark.parametrize("datagram, reason", [
    (lambda: forged_plan(2, 6), "header(horizon)"),              # a plan of another length
    (lambda: forged_plan(3, 7), "future_period"),                # a plan for a later period
    (lambda: forged_plan(3, 6, n_support=3 * 6 + 1), "header(n_support)"),   # longer than H·n
])
def test_a_forged_plan_is_rejected_before_decode(datagram, reason, monkeypatch):
    import channel.receive as receive
    monkeypatch.setattr(receive, "decode", lambda p: pytest.fail("decoded a plan that cannot be ours"))
    rx = Receiver(Expected("SPARSE_CONTROL", (1, 1), 11, "complex", CodecConfig(), horizon=3))
    rx.begin(6)
    out = rx.feed(datagram())
    assert (out.kind, out.reason) == ("rejected", reason)


def test_a_frame_announcing_an_impossible_horizon_and_a_plan_to_a_one_period_receiver_are_refused():
    frame = bytearray(forged_plan(3, 6))
    from channel import wire
    frame[wire.HEADER_LEN + 20] = 99                    # horizon byte of SPARSE_PLAN, re-checksummed below
    body = bytes(frame[:-2])
    from channel.framing import _PLAN_CRC_EXTRA
    frame[-2:] = wire.crc16(body[1:], _PLAN_CRC_EXTRA)
    rx = Receiver(Expected("SPARSE_CONTROL", (1, 1), 11, "complex", CodecConfig(), horizon=3))
    rx.begin(6)
    assert rx.feed(bytes(frame)).reason == "bad_field(horizon)"
    one = Receiver(Expected("SPARSE_CONTROL", (1, 1), 11, "complex", CodecConfig()))
    one.begin(6)
    assert one.feed(forged_plan(3, 6)).reason == "unexpected_message"


@pytest.mark.parametrize("over, words", [
    ({"control.method": "l2-truncated"}, "l2-truncated"),
    ({"control.horizon": 50}, "H ≤ 32"),
])
def test_what_a_plan_cannot_be_is_refused_before_any_run(over, words):
    with pytest.raises(ConfigError, match=words):
        resolve("paper", overrides={"control.horizon": 4, **over})


def test_cosim_frame_shows_a_plan_as_sparse_plan(capsys):
    from cosim.cli import main
    assert main(["frame", "--k", "5", "--set", "control.horizon=3", "control.iterations=50"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("the plan Θ[5] of H = 3 periods") and "42102 (SPARSE_PLAN)" in out
    assert "horizon              3" in out


@pytest.mark.parametrize("method", ["l2", "l1"])
def test_with_delay_compensation_the_plan_predicts_the_delayed_first_entry(method):
    """control.delay_compensation = fixed: the plan's first entry switches in at d̂'s knot with the previous plan's
    entry for this period playing before it, the later entries play from the period starts; the plan's predicted
    states are the continuous plant's under exactly that (1e-10 relative)."""
    from cosim.control.ppc import delayed_maps
    from cosim.plant.interface import DacOutput
    cfg = exact(3, **{"control.method": method, "control.delay_compensation": "fixed", "control.delay_s": 0.3})
    setup = prepare(cfg)
    setup.plant.close()
    ctrl = Controller(setup.model, setup.settings, setup.reference, 0)
    ctrl.plan(4, np.array([0.2, 0.1]))
    pre = ctrl.ppc.pre_arrival()
    assert np.any(pre)
    x0 = np.array([0.4, -0.3])
    rows = np.array([real_coordinates(p, "complex") for p in ctrl.plan(5, x0)])
    knot = ctrl.last_delay_knot
    assert knot == int(np.ceil(0.3 / setup.dac.step))
    got, x = [x0], x0
    for j, theta in enumerate(rows):
        u = DacOutput.switched(setup.dac, theta, knot, pre) if j == 0 else DacOutput.of(setup.dac, theta)
        _, x = simulate(cfg, x, u)
        got.append(x)
    real = real_model(setup)
    A, Gm = np.asarray(real.A_T), np.asarray(real.Gamma_T)
    d = knot * setup.dac.step
    Gamma_d = ctrl.delay.delayed.Gamma_post(d)
    want = [x0, A @ x0 + (Gm - Gamma_d) @ pre + Gamma_d @ rows[0]]
    for theta in rows[1:]:
        want.append(A @ want[-1] + Gm @ theta)
    assert np.max(np.abs(np.array(got) - np.array(want))) <= 1e-10 * max(1.0, np.abs(want).max())
    t = ctrl.times                                    # and the stacked outputs are those of the delayed maps
    G_d = ctrl.delay.delayed.G_post(t, d, real.G(t))
    R, F, C = delayed_maps(G_d, real.G(t) - G_d, real.H(t), A, Gm, Gamma_d, real.G(t), 3)
    y0 = real.H(t) @ x0 + (real.G(t) - G_d) @ pre + G_d @ rows[0]
    assert np.allclose((F @ x0 + R @ rows.ravel() + C @ pre)[:t.size], y0, rtol=0, atol=1e-10 * np.abs(y0).max())
