"""``crank_sim engine`` and ``crank_sim modes --rpm``: the documented JSON contracts."""

import json

import numpy as np
import pytest

from crank_sim.cli import main


def test_engine_json_meets_the_published_figures_and_is_consistent(capsys, tmp_path):
    png = tmp_path / "engine.png"
    assert main(["engine", "--rpm-range", "1000:6000", "--step", "100", "--json",
                 "--plot", str(png)]) == 0
    d = json.loads(capsys.readouterr().out)
    for key in ("rpm", "indicated_torque_nm", "brake_torque_nm", "power_kw",
                "peak_pressure_bar", "imep_bar"):
        assert len(d[key]) == 51, key
    rpm, brake = np.array(d["rpm"]), np.array(d["brake_torque_nm"])
    assert brake[rpm == 1900.0][0] == pytest.approx(145.0, rel=0.05)
    assert np.array(d["power_kw"])[rpm == 5500.0][0] == pytest.approx(62.5, rel=0.05)
    # P = T omega and imep = 4 pi T_i / V_d, recomputed here
    np.testing.assert_allclose(d["power_kw"], brake * rpm * np.pi / 30 / 1e3, rtol=1e-12)
    vd = 2 * np.pi / 4 * 0.0805**2 * 0.086
    np.testing.assert_allclose(d["imep_bar"], np.array(d["indicated_torque_nm"]) * 4 * np.pi
                               / vd / 1e5, rtol=1e-9)
    assert np.all(np.array(d["indicated_torque_nm"]) > brake)  # friction
    assert png.stat().st_size > 10_000


def test_modes_at_speed_returns_the_speed_dependent_matrices(capsys):
    assert main(["modes", "--json"]) == 0
    rest = json.loads(capsys.readouterr().out)
    assert main(["modes", "--json", "--rpm", "3000", "--set", "speed_terms=full"]) == 0
    fast = json.loads(capsys.readouterr().out)
    omega = 3000 * np.pi / 30
    G, Kc = np.array(fast["G"]), np.array(fast["Kc"])
    np.testing.assert_allclose(G, -G.T)  # gyroscopic: skew
    np.testing.assert_allclose(np.array(fast["C"]) - omega * G, rest["C"], atol=1e-9)
    np.testing.assert_allclose(np.array(fast["K"]) + omega**2 * Kc, rest["K"], rtol=1e-12)
    assert fast["rpm"] == 3000.0 and rest["rpm"] == 0.0
    assert np.abs(G).max() > 0 and np.abs(Kc).max() > 0
    # the bending pairs split (whirl w0 -/+ Omega in the rotating frame): they move apart
    assert fast["frequencies_hz"][-1] > rest["frequencies_hz"][-1]
    assert fast["frequencies_hz"][-4] < rest["frequencies_hz"][-4]


@pytest.mark.parametrize("args, expected", [
    (["engine", "--rpm-range", "6000:1000"], "--rpm-range"),
    (["engine", "--rpm-range", "1000:9000"], "speed_rpm"),
    (["engine", "--load", "2"], "load"),
    (["modes", "--rpm", "-1"], "speed_rpm"),
])
def test_engine_and_modes_bad_input_is_one_line(args, expected, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0]
