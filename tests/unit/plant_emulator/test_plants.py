"""Plant dynamics: mass matrices, energy, RK4 order, saturation, encoders, payload, disturbance."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controller.errors import ConfigError, PlantInputError, TarcHilError
from plant_emulator.config import Arm2Config, DisturbanceConfig, FrictionConfig, Pioneer3DXConfig
from plant_emulator.plant import Arm2, Pioneer3DX, PlantState, make_plant, pioneer_inertial_parameters

NO_FRICTION = FrictionConfig(viscous_nms_per_rad=0.0, coulomb_nm=0.0)
NO_DIST = DisturbanceConfig(amplitude_nm=0.0)


def _ideal_wmr(**kw: object) -> Pioneer3DX:
    return Pioneer3DX(Pioneer3DXConfig(friction=NO_FRICTION, disturbance=NO_DIST, **kw))


def _ideal_arm(**kw: object) -> Arm2:
    return Arm2(Arm2Config(friction=NO_FRICTION, disturbance=NO_DIST, **kw))


def _spd(m: np.ndarray) -> bool:
    return bool(np.allclose(m, m.T, rtol=0, atol=1e-15) and np.min(np.linalg.eigvalsh(m)) > 0.0)


def test_mass_matrices_symmetric_positive_definite() -> None:
    for payload in (0.0, 17.0):
        wmr = Pioneer3DX(Pioneer3DXConfig(payload_kg=payload))
        assert _spd(wmr.mass_matrix()) and _spd(wmr.nominal_mass_matrix())
        arm = Arm2(Arm2Config(payload_kg=payload))
        for q2 in np.linspace(-math.pi, math.pi, 13):
            assert _spd(arm.mass_matrix([0.3, q2]))
        assert _spd(arm.nominal_mass_matrix())


def test_pioneer_mass_matrix_formula() -> None:
    c = Pioneer3DXConfig()
    R, L, mc, mw, d, Ic = (c.wheel_radius_m, c.half_track_m, c.body_mass_kg, c.wheel_mass_kg,
                          c.com_offset_m, c.body_inertia_kgm2)
    m = mc + 2 * mw
    Iw, Im = mw * R**2 / 2, mw * R**2 / 4
    I = Ic + mc * d**2 + 2 * mw * L**2 + 2 * Im
    M = Pioneer3DX(c).mass_matrix()
    assert math.isclose(M[0, 0], Iw + R**2 * (m * L**2 + I) / (4 * L**2), rel_tol=1e-14)
    assert math.isclose(M[0, 1], R**2 * (m * L**2 - I) / (4 * L**2), rel_tol=1e-14)
    assert M[0, 0] == M[1, 1] and M[0, 1] == M[1, 0]


def test_payload_increases_mass_matrix() -> None:
    base = Pioneer3DX(Pioneer3DXConfig())
    loaded = Pioneer3DX(Pioneer3DXConfig(payload_kg=10.0))
    np.testing.assert_array_equal(base.mass_matrix(), base.nominal_mass_matrix())
    np.testing.assert_array_equal(loaded.nominal_mass_matrix(), base.nominal_mass_matrix())
    diff = loaded.mass_matrix() - loaded.nominal_mass_matrix()
    assert np.min(np.linalg.eigvalsh(diff)) > 0.0
    p = pioneer_inertial_parameters(loaded.config)
    assert math.isclose(p.m_kg, 19.0) and math.isclose(p.com_offset_m, (8 * 0.05 + 10 * 0.10) / 18)
    # I_c' + m_c' d'² = I_c + m_c d² + ½ m_p r_p² + m_p d_p²
    assert math.isclose(p.body_inertia_kgm2 + p.body_mass_kg * p.com_offset_m**2,
                        0.231 + 8 * 0.05**2 + 0.5 * 10 * 0.12**2 + 10 * 0.10**2, rel_tol=1e-13)

    arm = Arm2(Arm2Config())
    arm_loaded = Arm2(Arm2Config(payload_kg=2.0))
    np.testing.assert_allclose(arm.mass_matrix([0.0, 0.0]), arm.nominal_mass_matrix(), rtol=1e-15)
    for q2 in (0.0, 1.0, 2.5):
        diff = arm_loaded.mass_matrix([0.0, q2]) - arm.mass_matrix([0.0, q2])
        assert np.min(np.linalg.eigvalsh(diff)) >= -1e-12 and np.trace(diff) > 0.0


def test_wmr_kinetic_energy_conserved_without_friction() -> None:
    wmr = _ideal_wmr()
    wmr.reset(qdot0=[6.0, -2.0])
    e0 = wmr.kinetic_energy_j()
    w0 = wmr.state.qdot.copy()
    for _ in range(500):
        wmr.advance(np.zeros(2), 0.01)
    assert abs(wmr.kinetic_energy_j() - e0) < 1e-10 * e0
    assert np.max(np.abs(wmr.state.qdot - w0)) > 0.1  # the V term really acts (exchanges energy)


def test_wmr_spin_with_com_offset_drifts_forward_and_centred_spins_in_place() -> None:
    wmr = _ideal_wmr()  # d = 0.05 m: centrifugal m_c d ω² pushes the axle forward
    wmr.reset()
    for _ in range(100):
        wmr.advance(np.array([1.0, -1.0]), 0.01)
    v = wmr.config.wheel_radius_m * float(np.sum(wmr.state.qdot)) / 2
    assert v > 0.0
    centred = _ideal_wmr(com_offset_m=0.0)
    centred.reset(pose0=(1.0, 2.0, 0.5))
    for _ in range(100):
        centred.advance(np.array([1.0, -1.0]), 0.01)
    x, y, phi = centred.state.pose
    assert abs(x - 1.0) < 1e-12 and abs(y - 2.0) < 1e-12 and phi > 0.5 + 0.5


def test_wmr_equal_torques_drive_straight() -> None:
    wmr = _ideal_wmr()
    wmr.reset(pose0=(0.0, 0.0, 0.3))
    for _ in range(100):
        wmr.advance(np.array([1.0, 1.0]), 0.01)
    x, y, phi = wmr.state.pose
    assert phi == pytest.approx(0.3, abs=1e-14)
    assert x > 0.1 and math.isclose(y / x, math.tan(0.3), rel_tol=1e-12)
    s = wmr.state
    assert s.qdot[0] == pytest.approx(s.qdot[1], abs=1e-12)
    assert math.isclose(math.hypot(x, y), wmr.config.wheel_radius_m * s.q[0], rel_tol=1e-10)


def test_wmr_heading_consistent_with_wheel_angles() -> None:
    wmr = Pioneer3DX(Pioneer3DXConfig())
    wmr.reset(seed=4, pose0=(0.0, 0.0, 0.7))
    for k in range(300):
        wmr.advance(np.array([2.0 * math.sin(0.05 * k), 1.5]), 0.01)
    s = wmr.state
    c = wmr.config
    assert s.pose[2] == pytest.approx(0.7 + c.wheel_radius_m * (s.q[0] - s.q[1]) / (2 * c.half_track_m), abs=1e-10)


def test_arm_total_energy_conserved_with_gravity() -> None:
    arm = _ideal_arm(payload_kg=1.0)
    arm.reset(q0=[0.3, 0.5], qdot0=[1.0, -2.0])
    e0 = arm.energy_j()
    for _ in range(300):
        arm.advance(np.zeros(2), 0.01)
    assert abs(arm.energy_j() - e0) < 1e-8 * max(1.0, abs(e0))
    assert abs(arm.state.q[0] - 0.3) > 0.1  # it really swung


def _final_state(plant: Pioneer3DX | Arm2, tau: np.ndarray, t_end: float, **reset: object) -> np.ndarray:
    plant.reset(**reset)
    for _ in range(int(round(t_end / 0.02))):
        plant.advance(tau, 0.02)
    s = plant.state
    extra = list(s.pose) if s.pose is not None else []
    return np.concatenate((s.q, s.qdot, extra))


@pytest.mark.parametrize("kind", ["arm2", "pioneer3dx"])
def test_rk4_converges_at_fourth_order(kind: str) -> None:
    """Halving the substep cuts the error by ~16 (friction smooth: viscous only; disturbance on)."""
    smooth = FrictionConfig(coulomb_nm=0.0)
    if kind == "arm2":
        subs = [0.004, 0.002, 0.001, 0.0000625]
    else:
        subs = [0.01, 0.005, 0.0025, 0.000125]
    finals = []
    for h in subs:
        if kind == "arm2":
            arm = Arm2(Arm2Config(substep_s=h, friction=smooth, disturbance=DisturbanceConfig(amplitude_nm=2.0)))
            finals.append(_final_state(arm, np.array([5.0, 2.0]), 0.4, q0=[0.3, 0.5], seed=2))
        else:
            wmr = Pioneer3DX(Pioneer3DXConfig(substep_s=h, friction=smooth,
                                              disturbance=DisturbanceConfig(amplitude_nm=0.5)))
            finals.append(_final_state(wmr, np.array([2.0, -0.5]), 2.0, qdot0=[10.0, -8.0], seed=2))
    ref = finals[-1]
    errs = [float(np.linalg.norm(f - ref)) for f in finals[:-1]]
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    assert all(13.0 < r < 19.0 for r in ratios), (errs, ratios)


def test_zero_order_hold_is_independent_of_call_granularity() -> None:
    a = Pioneer3DX(Pioneer3DXConfig())
    b = Pioneer3DX(Pioneer3DXConfig())
    a.reset(seed=5)
    b.reset(seed=5)
    tau = np.array([1.3, -0.4])
    a.advance(tau, 0.01)
    for _ in range(20):
        b.advance(tau, 0.0005)
    np.testing.assert_allclose(a.state.q, b.state.q, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a.state.qdot, b.state.qdot, rtol=0, atol=1e-12)
    assert a.state.t_s == pytest.approx(0.01, abs=1e-15) and b.state.t_s == pytest.approx(0.01, abs=1e-15)


def test_saturation_clips_and_flags() -> None:
    for plant in (Pioneer3DX(Pioneer3DXConfig()), Arm2(Arm2Config())):
        lim = plant.config.torque_limit_nm
        plant.advance(np.array([lim * 2, -lim * 3]), 0.001)
        s = plant.state
        np.testing.assert_array_equal(s.tau_applied_nm, [lim, -lim])
        np.testing.assert_array_equal(s.saturated, [True, True])
        plant.advance(np.array([lim * 0.5, -lim * 1.01]), 0.001)
        s = plant.state
        np.testing.assert_array_equal(s.tau_applied_nm, [lim * 0.5, -lim])
        np.testing.assert_array_equal(s.saturated, [False, True])
        plant.advance(np.array([lim, -lim * 0.99]), 0.001)  # exactly at the limit: saturated
        np.testing.assert_array_equal(plant.state.saturated, [True, False])
    # the clipped torque is what acts: same motion as commanding the limit
    a, b = _ideal_wmr(), _ideal_wmr()
    a.advance(np.array([100.0, -50.0]), 0.1)
    b.advance(np.array([6.0, -6.0]), 0.1)
    np.testing.assert_array_equal(a.state.q, b.state.q)


def test_encoder_quantisation_floors_to_tick() -> None:
    for plant in (Pioneer3DX(Pioneer3DXConfig()), Arm2(Arm2Config())):
        tick = 2 * math.pi / plant.config.ticks_per_rev
        assert plant.rad_per_tick == pytest.approx(tick, rel=1e-15)
        plant.reset(q0=[2.5 * tick, -2.5 * tick])
        np.testing.assert_array_equal(plant.measure_ticks(), [2, -3])
        np.testing.assert_allclose(plant.measure(), [2 * tick, -3 * tick], rtol=1e-15)
        rng = np.random.default_rng(0)
        for q in rng.uniform(-500.0, 500.0, (20, 2)):
            plant.reset(q0=q)
            m = plant.measure()
            np.testing.assert_allclose(m, np.floor(q * plant.config.ticks_per_rev / (2 * math.pi)) * tick,
                                       rtol=0, atol=1e-12)
            assert np.all(q - m >= -1e-12) and np.all(q - m < tick + 1e-12)


def test_disturbance_bounded_and_seeded() -> None:
    cfg = Pioneer3DXConfig(disturbance=DisturbanceConfig(amplitude_nm=0.4, frequencies_hz=[0.3, 1.1, 2.7, 5.0]))
    ts = np.linspace(0.0, 60.0, 6001)
    a, b, c = Pioneer3DX(cfg), Pioneer3DX(cfg), Pioneer3DX(cfg)
    a.reset(seed=11)
    b.reset(seed=11)
    c.reset(seed=12)
    da = np.array([a.disturbance_nm(t) for t in ts])
    db = np.array([b.disturbance_nm(t) for t in ts])
    dc = np.array([c.disturbance_nm(t) for t in ts])
    assert np.max(np.abs(da)) <= 0.4 and np.max(np.abs(da)) > 0.2
    np.testing.assert_array_equal(da, db)
    assert np.max(np.abs(da - dc)) > 0.05
    assert np.max(np.abs(da[:, 0] - da[:, 1])) > 0.05  # independent phases per axis
    # and it drives the plant reproducibly
    for p in (a, b, c):
        for _ in range(50):
            p.advance(np.zeros(2), 0.01)
    np.testing.assert_array_equal(a.state.q, b.state.q)
    assert not np.array_equal(a.state.q, c.state.q)
    np.testing.assert_array_equal(a.state.disturbance_nm, a.disturbance_nm(a.state.t_s))
    arm = Arm2(Arm2Config(disturbance=DisturbanceConfig(amplitude_nm=1.5)))
    arm.reset(seed=3)
    assert max(float(np.max(np.abs(arm.disturbance_nm(t)))) for t in ts) <= 1.5


def test_bad_torque_raises_plant_input_error() -> None:
    assert issubclass(PlantInputError, TarcHilError)
    for plant in (Pioneer3DX(Pioneer3DXConfig()), Arm2(Arm2Config())):
        for bad in (np.array([np.nan, 0.0]), np.array([0.0, np.inf]), np.zeros(3), np.zeros((2, 1)),
                    np.zeros(1), ["a", "b"], None, 1.0):
            with pytest.raises(PlantInputError):
                plant.advance(bad, 0.01)  # type: ignore[arg-type]
        for bad_dt in (-0.01, float("nan"), float("inf")):
            with pytest.raises(PlantInputError):
                plant.advance(np.zeros(2), bad_dt)
        with pytest.raises(PlantInputError):
            plant.reset(q0=[0.0, float("nan")])
        assert plant.state.t_s == 0.0  # nothing moved
    with pytest.raises(PlantInputError):
        Pioneer3DX(Pioneer3DXConfig()).reset(pose0=(0.0, 0.0))  # type: ignore[arg-type]


def test_state_snapshot_and_acceleration() -> None:
    wmr = Pioneer3DX(Pioneer3DXConfig(friction=NO_FRICTION))
    wmr.reset(t0_s=5.0, seed=1, pose0=(1.0, -1.0, 0.2))
    s0 = wmr.state
    assert isinstance(s0, PlantState) and s0.t_s == 5.0 and s0.pose == (1.0, -1.0, 0.2)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s0.t_s = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        s0.q[0] = 1.0
    tau = np.array([2.0, 1.0])
    wmr.advance(tau, 0.0)  # latch the torque only
    s1 = wmr.state
    wmr.advance(tau, 1e-5)
    s2 = wmr.state
    np.testing.assert_allclose((s2.qdot - s1.qdot) / 1e-5, s1.qddot, rtol=1e-4)
    np.testing.assert_allclose(s1.qddot, np.linalg.solve(wmr.mass_matrix(), tau - s1.disturbance_nm), rtol=1e-12)
    assert Arm2(Arm2Config()).state.pose is None


def test_make_plant() -> None:
    assert isinstance(make_plant("pioneer3dx", Pioneer3DXConfig()), Pioneer3DX)
    arm = make_plant("arm2", Arm2Config())
    assert isinstance(arm, Arm2) and arm.n == 2
    with pytest.raises(ConfigError):
        make_plant("tricycle", Arm2Config())
    with pytest.raises(ConfigError):
        make_plant("arm2", Pioneer3DXConfig())


def test_truth_lists_are_the_states_values() -> None:
    """What the plant node publishes as truth (``truth_lists``) is ``state``'s q, q̇, τ, saturation, pose."""
    for plant in (Pioneer3DX(Pioneer3DXConfig()), Arm2(Arm2Config())):
        lim = plant.config.torque_limit_nm
        plant.advance(np.array([lim * 2, 0.3 * lim]), 0.05)
        q, qdot, tau, sat, pose = plant.truth_lists()
        s = plant.state
        assert q == s.q.tolist() and qdot == s.qdot.tolist() and tau == s.tau_applied_nm.tolist()
        assert sat == [True, False] == s.saturated.tolist()
        assert pose == (None if s.pose is None else list(s.pose))
        assert all(type(v) is float for v in q + qdot + tau + (pose or [])) and all(type(b) is bool for b in sat)
    assert pose is None and Pioneer3DX(Pioneer3DXConfig()).truth_lists()[4] == [0.0, 0.0, 0.0]
