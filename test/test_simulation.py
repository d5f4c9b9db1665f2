"""Generalised loads and operating states of the simulator against docs/model.md and public data"""

import numpy as np
import pytest

from crank_sim.parameters import Parameters
from crank_sim.simulation import CYCLE, RPM, Simulator, _Kinematics

P = Parameters()


def cycle(rpm, load, n=1440):
    th = np.linspace(0.0, CYCLE, n + 1)[:-1]
    return _Kinematics(th, np.full(n, rpm * RPM), np.zeros(n), np.full(n, load))


def test_load_mapping_is_the_virtual_work_of_the_pin_forces():
    """Q[u_n] = F_r + m_w R Omega^2, Q[u_t] = F_t, Q[phi_L] = R (F_t1 + F_t2) (docs/model.md)."""
    sim = Simulator(P.updated({"damper": "none"}))
    kin = cycle(4000.0, 0.7)
    Q = sim.loads(kin)
    pins = sim.excitation.pin_forces(kin.theta, kin.omega, kin.omega_dot, kin.load)
    i = sim.model.index
    centrifugal = P["m_w"] * P["R"] * (4000.0 * RPM) ** 2
    np.testing.assert_allclose(Q[:, i("u_n1")], pins.radial[:, 0] + centrifugal, rtol=1e-12)
    np.testing.assert_allclose(Q[:, i("u_n2")], pins.radial[:, 1] + centrifugal, rtol=1e-12)
    np.testing.assert_allclose(Q[:, i("u_t1")], pins.tangential[:, 0], rtol=1e-12)
    np.testing.assert_allclose(Q[:, i("phi_L")], P["R"] * pins.tangential.sum(axis=1),
                               rtol=1e-12, atol=1e-9)
    assert np.abs(Q[:, i("phi_P")]).max() == 0.0  # nothing drives the pulley directly


def test_full_load_static_twist_carries_the_public_torque():
    """At 1900 rpm full load the driveline spring carries 145 N m brake + friction."""
    sim = Simulator(P.updated({"speed_rpm": 1900.0, "load": 1.0}))
    q, _ = sim.state()
    torque = q[sim.model.index("phi_L")] * P["k_d"]  # N m through the dyno coupling
    friction = sim.excitation.friction_torque()
    assert torque - friction == pytest.approx(145.0, rel=0.02)
    assert torque > 0  # the engine drives: the flywheel leads the dynamometer


def test_speed_ramp_loads_the_driveline_with_the_inertia_torque():
    """Accelerating at Omega' needs -Omega' M r: the flywheel lags by J Omega' / k_d."""
    base = P.updated({"speed_rpm": 2000.0, "load": 0.0, "max_speed_rate": 20000.0})
    hold, ramp = Simulator(base), Simulator(base)
    ramp.set_commands(speed_rpm=6000.0)  # 0.2 s at 20000 rpm/s
    iL = hold.model.index("phi_L")
    a = np.vstack([hold.advance(200).q for _ in range(15)])[:, iL]
    b = np.vstack([ramp.advance(200).q for _ in range(15)])
    omega_dot = 20000.0 * RPM
    inertia = ramp.model.rigid @ ramp.model.M @ ramp.model.rigid  # J of the whole train
    lag = np.mean(b[1000:3000, iL]) - np.mean(a[1000:3000])
    # the speed differs too (inertia forces ~ Omega^2), so compare with a tolerance
    assert lag == pytest.approx(-inertia * omega_dot / P["k_d"], rel=0.15)


@pytest.mark.parametrize("damper", ["rubber", "none"])
def test_free_boundary_starts_static_without_rigid_motion(damper):
    p = P.updated({"boundary": "free", "damper": damper, "speed_rpm": 2500.0, "load": 1.0})
    sim = Simulator(p)
    q, qd = sim.state()
    m = sim.model
    assert abs(m.rigid @ m.M @ q) < 1e-12 * np.abs(m.M @ q).max()
    Qm = sim.loads(cycle(2500.0, 1.0)).mean(axis=0)
    residual = m.K @ q - Qm  # statics in the complement: only a rigid-body part remains
    Pm = sim._P
    assert np.linalg.norm(Pm.T @ residual) < 1e-6 * np.linalg.norm(Pm.T @ Qm)  # was 0.5
