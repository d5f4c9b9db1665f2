"""Sensor models: encoder IAS at the pulley and the bearing accelerometer."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from crank_sim.parameters import Parameters
from crank_sim.sensors import (
    ACCELEROMETER_COLUMNS,
    ENCODER_COLUMNS,
    TOPIC_ACCELEROMETER,
    TOPIC_ENCODER,
    Accelerometer,
    EncoderIAS,
    make_sensors,
    result_blocks,
)
from crank_sim.simulation import Simulator, simulate

DOFS = ("u_n1", "u_n2", "phi_L", "u_t1", "u_t2", "phi_P")
MODEL = SimpleNamespace(dofs=DOFS, M=np.eye(6), C=np.zeros((6, 6)), K=np.eye(6))
#: An ideal encoder: no line error, no jitter, a 10 GHz timer.
IDEAL = {"encoder_line_error": 0.0, "encoder_jitter": 0.0, "encoder_clock": 1e10}


def synthetic(rpm: float, duration: float, fs: float = 100000.0, phi=None, q_const=None):
    """Blocks of a constant-speed run; phi(t) on phi_P, constant q elsewhere (Q = K q)."""
    n = int(round(duration * fs))
    t = np.arange(1, n + 1) / fs
    q = np.zeros((n, 6)) if q_const is None else np.tile(q_const, (n, 1))
    if phi is not None:
        q[:, 5] = phi(t)
    w = rpm * np.pi / 30.0
    return SimpleNamespace(t=t, q=q, qd=np.zeros_like(q), Q=q.copy(), rpm=np.full(n, rpm),
                           theta=(w * t) % (4 * np.pi))


def split(block, size: int):
    for a in range(0, block.t.size, size):
        yield SimpleNamespace(**{k: v[a:a + size] for k, v in vars(block).items()})


def feed(sensor, blocks) -> np.ndarray:
    return np.vstack([sensor.process(b) for b in blocks])


def pulses(sensor, blocks) -> np.ndarray:
    out = []
    for b in blocks:
        sensor.process(b)
        out.append(sensor.last_pulses)
    return np.vstack(out)


def test_columns_and_topics():
    assert ENCODER_COLUMNS[0] == "t" and ACCELEROMETER_COLUMNS[0] == "t"
    assert TOPIC_ENCODER == "sensors/encoder_ias" and TOPIC_ACCELEROMETER == "sensors/accelerometer"
    assert make_sensors(Parameters(), MODEL) == {}
    both = make_sensors(Parameters().updated({"encoder_enabled": True,
                                              "accelerometer_enabled": True}), MODEL)
    assert isinstance(both[TOPIC_ENCODER], EncoderIAS)
    assert isinstance(both[TOPIC_ACCELEROMETER], Accelerometer)


def test_ideal_encoder_reads_the_mean_pulley_speed_of_each_pulse():
    amp, f = 2e-3, 120.0
    block = synthetic(3000.0, 0.2, phi=lambda t: amp * np.sin(2 * np.pi * f * t))
    enc = EncoderIAS(Parameters().updated(IDEAL), MODEL)
    pl = pulses(enc, split(block, 1000))
    t0, t1 = pl[:-1, 0], pl[1:, 0]
    w = 3000.0 * np.pi / 30.0
    phi = lambda t: amp * np.sin(2 * np.pi * f * t)  # noqa: E731
    exact = (w + (phi(t1) - phi(t0)) / (t1 - t0)) * 30.0 / np.pi
    assert np.abs(pl[1:, 1] - exact).max() < 0.02  # rpm, of a 29 rpm peak-to-peak signal
    assert np.ptp(pl[:, 1]) == pytest.approx(2 * amp * 2 * np.pi * f * 30 / np.pi, rel=0.02)


def test_encoder_ias_mean_equals_the_speed():
    p = Parameters().updated({"fs": 10000.0, "speed_rpm": 2000.0, "load": 1.0})
    r = simulate(p, 1.3)
    ias = feed(EncoderIAS(p, r), result_blocks(r, 1000))
    assert ias.shape[1] == 2
    assert np.allclose(np.diff(ias[:, 0]), 1.0 / p["encoder_rate"])
    steady = ias[ias[:, 0] >= 0.1]
    n_cycles = int((steady[-1, 0] - steady[0, 0]) * 2000.0 / 120.0)
    whole = steady[: int(round(n_cycles * 120.0 / 2000.0 * p["encoder_rate"]))]
    assert whole[:, 1].mean() == pytest.approx(2000.0, rel=2e-4)


def test_encoder_noise_statistics_with_a_seed():
    rpm, lines = 1500.0, 360
    block = synthetic(rpm, 0.4, fs=50000.0)
    period = 60.0 / rpm / lines
    jitter = 2e-7
    p = Parameters().updated({**IDEAL, "encoder_jitter": jitter, "sensor_seed": 7})
    dev = pulses(EncoderIAS(p, MODEL), split(block, 4096))[:, 1] / rpm - 1.0
    # one pulse interval is the difference of two independent edge jitters
    assert dev.std() == pytest.approx(np.sqrt(2) * jitter / period, rel=0.1)
    err = 1e-4
    p = Parameters().updated({**IDEAL, "encoder_line_error": err, "sensor_seed": 7})
    enc = EncoderIAS(p, MODEL)
    assert np.sqrt(np.mean(enc.line_error**2)) == pytest.approx(err, rel=1e-9)
    ias = pulses(enc, split(block, 4096))[:, 1]
    assert (ias / rpm - 1.0).std() == pytest.approx(np.sqrt(2) * err / (2 * np.pi / lines),
                                                    rel=0.15)
    # a fixed graduation pattern repeats every revolution
    assert np.allclose(ias[lines + 5: 2 * lines], ias[5:lines], rtol=1e-9)
    # the timer quantises: with a 1 MHz clock every pulse lasts a whole number of ticks
    p = Parameters().updated({**IDEAL, "encoder_clock": 1e6})
    edges = pulses(EncoderIAS(p, MODEL), split(block, 4096))[:, 0]
    assert np.allclose(edges * 1e6, np.round(edges * 1e6), atol=1e-6)


def test_sensors_are_reproducible_and_independent_of_block_size():
    p = Parameters().updated({"fs": 10000.0, "speed_rpm": 2500.0, "load": 0.5,
                              "encoder_jitter": 1e-6, "accelerometer_noise": 1.0,
                              "accelerometer_rate": 4000.0})
    r = simulate(p, 0.3)
    for cls in (EncoderIAS, Accelerometer):
        a = feed(cls(p, r), result_blocks(r, 3000))
        b = feed(cls(p, r), result_blocks(r, 217))
        assert np.array_equal(a, b), cls.__name__
        c = feed(cls(p.updated({"sensor_seed": 1}), r), result_blocks(r, 3000))
        assert not np.array_equal(a, c), cls.__name__
    # the live simulator's blocks give the same stream as the batch result
    sim = Simulator(p)
    enc, acc = EncoderIAS(p, sim.model), Accelerometer(p, sim.model)
    blocks = [sim.advance(300) for _ in range(10)]
    assert np.allclose(feed(enc, blocks), feed(EncoderIAS(p, r), result_blocks(r, 3000)))
    assert np.allclose(feed(acc, blocks), feed(Accelerometer(p, r), result_blocks(r, 3000)))


def test_accelerometer_sees_a_rotating_static_deflection_at_order_one():
    rpm, d = 3000.0, 1e-5
    w = rpm * np.pi / 30.0
    q0 = np.zeros(6)
    q0[0] = q0[1] = d  # radial deflection of both cranks, at rest in the rotating frame
    block = synthetic(rpm, 0.1, fs=20000.0, q_const=q0)
    quiet = {"accelerometer_noise": 0.0, "accelerometer_bits": 32, "accelerometer_rate": 20000.0}
    for gamma in (0.0, 90.0):
        p = Parameters().updated({**quiet, "accelerometer_direction": gamma})
        out = feed(Accelerometer(p, MODEL), [block])
        expected = -w * w * d * np.cos(block.theta - np.radians(gamma))
        assert np.allclose(out[:, 0], block.t)
        assert np.allclose(out[:, 1], expected, atol=1e-6 * w * w * d)


def test_accelerometer_noise_resolution_and_rate():
    block = synthetic(2000.0, 0.5, fs=20000.0)  # no motion: only the noise is left
    p = Parameters().updated({"accelerometer_noise": 0.5, "accelerometer_rate": 5000.0,
                              "sensor_seed": 3})
    out = feed(Accelerometer(p, MODEL), split(block, 999))
    assert np.allclose(np.diff(out[:, 0]), 1.0 / 5000.0)
    assert out[:, 1].std() == pytest.approx(0.5, rel=0.05)
    assert abs(out[:, 1].mean()) < 0.05
    lsb = 2 * p["accelerometer_range"] / 2 ** p["accelerometer_bits"]
    assert np.allclose(out[:, 1] / lsb, np.round(out[:, 1] / lsb))
    loud = Parameters().updated({"accelerometer_noise": 1e3, "accelerometer_range": 10.0,
                                 "accelerometer_bits": 8})
    out = feed(Accelerometer(loud, MODEL), [block])
    assert out[:, 1].max() <= 10.0 and out[:, 1].min() >= -10.0
    assert np.unique(out[:, 1]).size <= 256
