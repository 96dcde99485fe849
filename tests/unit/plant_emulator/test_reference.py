"""Reference generators: derivative consistency, start at rest, path tracing, cross-track."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from controller.errors import ConfigError
from plant_emulator.config import Arm2Config, ArmTrajectoryConfig, PathConfig, Pioneer3DXConfig
from plant_emulator.reference import (
    CrossTrack,
    JointSineReference,
    WheelPathReference,
    cross_track_m,
    make_reference,
    path_derivatives,
    smoothstep5,
)

R_M = 0.0975
L_M = 0.165
KINDS = ["line", "circle", "figure8"]
# inside the ramp (incl. 0 and its end), just after, and well after (several laps)
TIMES = [0.0, 1e-3, 0.37, 1.0, 1.999, 2.0, 2.001, 3.3, 11.7, 19.9]


def _wheel_ref(kind: str, **kw: float) -> WheelPathReference:
    return WheelPathReference(PathConfig(kind=kind, **kw), R_M, L_M)


def _central(f, t: float, dt: float) -> np.ndarray:
    return (f(t + dt) - f(t - dt)) / (2.0 * dt)


@pytest.mark.parametrize("kind", KINDS)
def test_wheel_reference_derivatives_are_consistent(kind: str) -> None:
    ref = _wheel_ref(kind)
    dt = 1e-5
    for t in TIMES:
        s = ref.sample(t)
        fd_qd = _central(lambda x: ref.sample(x).q, t, dt)
        fd_qdd = _central(lambda x: ref.sample(x).qd, t, dt)
        np.testing.assert_allclose(s.qd, fd_qd, atol=2e-7, rtol=1e-8, err_msg=f"qd at t={t}")
        np.testing.assert_allclose(s.qdd, fd_qdd, atol=2e-6, rtol=1e-7, err_msg=f"qdd at t={t}")


@pytest.mark.parametrize("kind", KINDS)
def test_wheel_reference_starts_at_rest(kind: str) -> None:
    s = _wheel_ref(kind).sample(0.0)
    assert np.all(s.q == 0.0) and np.all(s.qd == 0.0) and np.all(s.qdd == 0.0)
    # before the start it holds still
    s = _wheel_ref(kind).sample(-1.0)
    assert np.all(s.qd == 0.0) and np.all(s.qdd == 0.0)


@pytest.mark.parametrize("kind", KINDS)
def test_wheel_rates_reach_nominal_speed_after_ramp(kind: str) -> None:
    ref = _wheel_ref(kind)
    v, _ = ref.unicycle(5.0)
    qd = ref.sample(5.0).qd
    assert math.isclose(R_M * (qd[0] + qd[1]) / 2.0, v, rel_tol=1e-12)
    if kind != "figure8":
        assert math.isclose(v, ref.path.speed_mps, rel_tol=1e-12)
    else:  # mean speed over one lap equals speed_mps
        lap_s = 2.0 * math.pi / ref.u_rate
        ts = np.linspace(5.0, 5.0 + lap_s, 4001)
        vs = np.array([ref.unicycle(t)[0] for t in ts])
        mean_v = np.trapezoid(vs, ts) / lap_s
        assert math.isclose(mean_v, ref.path.speed_mps, rel_tol=1e-5)


@pytest.mark.parametrize("kind", KINDS)
def test_integrated_unicycle_traces_the_path(kind: str) -> None:
    """Integrating the unicycle with the desired wheel rates reproduces p(u(t)) and the heading."""
    ref = _wheel_ref(kind)

    def f(t: float, z: np.ndarray) -> np.ndarray:
        qd = ref.sample(t).qd
        v = R_M * (qd[0] + qd[1]) / 2.0
        w = R_M * (qd[0] - qd[1]) / (2.0 * L_M)
        return np.array([v * math.cos(z[2]), v * math.sin(z[2]), w])

    z = np.array(ref.initial_pose())
    h = 2e-3
    t = 0.0
    for _ in range(int(round(12.0 / h))):
        k1 = f(t, z)
        k2 = f(t + h / 2, z + h / 2 * k1)
        k3 = f(t + h / 2, z + h / 2 * k2)
        k4 = f(t + h, z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
        if abs(t - round(t)) < h / 2:  # once per second
            np.testing.assert_allclose(z, ref.pose(t), atol=1e-8, err_msg=f"pose at t={t}")
    # wheel angles and heading agree: φ = φ0 + R(θ_R − θ_L)/(2L)
    q = ref.sample(t).q
    assert math.isclose(ref.pose(t)[2], ref.phi0_rad + R_M * (q[0] - q[1]) / (2 * L_M), abs_tol=1e-12)


def test_path_geometry_conventions() -> None:
    line = _wheel_ref("line")
    assert line.pose(10.0)[1] == 0.0 and line.pose(10.0)[0] > 0.0
    circle = _wheel_ref("circle", radius_m=1.5)
    assert circle.initial_pose() == (0.0, 0.0, 0.0)
    x, y, phi = circle.pose(4.0)
    assert y > 0.0 and phi > 0.0  # turns left
    assert math.isclose(math.hypot(x, y - 1.5), 1.5, rel_tol=1e-12)
    f8 = _wheel_ref("figure8", size_m=1.2)
    x0, y0, phi0 = f8.initial_pose()
    assert (x0, y0) == (0.0, 0.0) and math.isclose(phi0, math.pi / 4)
    xs = [f8.pose(t)[0] for t in np.linspace(0, 60, 3000)]
    assert math.isclose(max(xs), 1.2, rel_tol=1e-4)


def test_figure8_tables_match_quadrature() -> None:
    ref = _wheel_ref("figure8")
    path = ref.path

    def speed(u: float) -> float:
        _, _, x1, y1, *_ = path_derivatives(path, u, math)
        return math.hypot(x1, y1)

    def curv(u: float) -> float:
        _, _, x1, y1, x2, y2, *_ = path_derivatives(path, u, math)
        return (x1 * y2 - y1 * x2) / (x1 * x1 + y1 * y1)

    for u in np.random.default_rng(3).uniform(0.0, 4 * math.pi, 12):
        pts = list(np.arange(0.0, u, math.pi / 4)[1:])
        s = quad(speed, 0.0, u, epsabs=1e-12, epsrel=1e-12, limit=400, points=pts)[0]
        phi = quad(curv, 0.0, u, epsabs=1e-12, epsrel=1e-12, limit=400, points=pts)[0]
        assert abs(ref.arc_length_m(u) - s) < 1e-9
        assert abs(ref.heading_change_rad(u) - phi) < 1e-9
        th_r, th_l = ref.wheel_angles(u)
        assert abs(th_r - (s + L_M * phi) / R_M) < 1e-8 and abs(th_l - (s - L_M * phi) / R_M) < 1e-8


@pytest.mark.parametrize("kind", KINDS)
def test_cross_track_zero_on_path_and_offset_along_normal(kind: str) -> None:
    path = PathConfig(kind=kind)
    u_max = 2 * math.pi if kind == "figure8" else 6.0
    ct = CrossTrack(path, u_max=u_max)
    rng = np.random.default_rng(7)
    u = rng.uniform(0.05 * u_max, 0.95 * u_max, 200)
    if kind == "figure8":  # keep away from the self-crossing at the origin (u = 0, π, 2π)
        u = u[np.abs(np.sin(u)) > 0.3]
    x, y, x1, y1, x2, y2, *_ = path_derivatives(path, u, np)
    x = np.broadcast_to(x, u.shape)
    y = np.broadcast_to(y, u.shape)
    assert np.max(ct(x, y)) < 1e-6
    sp = np.hypot(x1, y1)
    nx, ny = -np.broadcast_to(y1, u.shape) / sp, np.broadcast_to(x1, u.shape) / sp
    radius = sp**3 / np.maximum(np.abs(x1 * y2 - y1 * x2), 1e-12)
    for offset in (0.03, -0.03):
        ok = radius > 3 * abs(offset)
        d = ct(x[ok] + offset * nx[ok], y[ok] + offset * ny[ok])
        np.testing.assert_allclose(d, abs(offset), atol=1e-6)
    # function form, and shape preserved
    d2 = cross_track_m(path, x.reshape(-1, 1)[:4], y.reshape(-1, 1)[:4], u_max=u_max)
    assert d2.shape == (4, 1)


def test_cross_track_line_and_whole_path_defaults() -> None:
    path = PathConfig(kind="line")
    d = cross_track_m(path, np.array([0.5, 3.0, -1.0]), np.array([0.2, -0.1, 0.0]))
    np.testing.assert_allclose(d, [0.2, 0.1, 1.0], atol=1e-15)
    np.testing.assert_allclose(CrossTrack(path, u_max=2.0).distance_m([5.0], [0.0]), [3.0])
    # a reference means its whole path; for a closed path that is one period
    circle = PathConfig(kind="circle", radius_m=1.0)
    ref = WheelPathReference(circle, R_M, L_M)
    ct = CrossTrack(circle, ref)
    assert ct.u_max == pytest.approx(2 * math.pi)
    np.testing.assert_allclose(ct.distance_m(np.array([0.0, 0.0]), np.array([1.0, 2.5])), [1.0, 0.5], atol=1e-7)
    with pytest.raises(ConfigError):
        CrossTrack(PathConfig(kind="figure8"), ref)
    with pytest.raises(ConfigError):
        CrossTrack(circle, -1.0)


def test_smoothstep() -> None:
    assert smoothstep5(0.0) == (0.0, 0.0, 0.0) and smoothstep5(1.0) == (1.0, 0.0, 0.0)
    s, ds, dds = smoothstep5(0.5)
    assert math.isclose(s, 0.5) and math.isclose(ds, 1.875) and math.isclose(dds, 0.0, abs_tol=1e-12)


def test_joint_sine_reference() -> None:
    cfg = ArmTrajectoryConfig()
    ref = JointSineReference(cfg)
    assert ref.n == 2
    s0 = ref.sample(0.0)
    np.testing.assert_array_equal(s0.q, cfg.q0_rad)
    assert np.all(s0.qd == 0.0) and np.all(s0.qdd == 0.0)
    dt = 1e-5
    for t in [0.0, 0.2, 0.5, 0.999, 1.0, 1.001, 2.5, 7.3]:
        s = ref.sample(t)
        np.testing.assert_allclose(s.qd, _central(lambda x: ref.sample(x).q, t, dt), atol=1e-8)
        if t != cfg.ramp_s:  # the quintic fade-in is C²: q⃛ jumps at ramp_s, so a central
            # difference of q̇ there is only first-order accurate (error ~ dt/4 · jump)
            np.testing.assert_allclose(s.qdd, _central(lambda x: ref.sample(x).qd, t, dt), atol=1e-6)
    # after the ramp it is the plain sinusoid
    t = 3.0
    expect = np.array(cfg.q0_rad) + np.array(cfg.amplitude_rad) * np.sin(2 * np.pi * np.array(cfg.frequency_hz) * t)
    np.testing.assert_allclose(ref.sample(t).q, expect, atol=1e-15)


def test_make_reference() -> None:
    ref = make_reference("pioneer3dx", Pioneer3DXConfig(), PathConfig(kind="circle"))
    assert isinstance(ref, WheelPathReference) and ref.R == 0.0975 and ref.L == 0.165
    assert isinstance(make_reference("arm2", Arm2Config(), ArmTrajectoryConfig()), JointSineReference)
    with pytest.raises(ConfigError):
        make_reference("arm2", Arm2Config(), PathConfig())
    with pytest.raises(ConfigError):
        make_reference("pioneer3dx", Pioneer3DXConfig(), ArmTrajectoryConfig())
    with pytest.raises(ConfigError):
        make_reference("tricycle", Pioneer3DXConfig(), PathConfig())


def test_make_reference_shares_one_reference_per_configuration_and_its_samples_are_read_only() -> None:
    """One object per configuration in a process (the figure eight's tables built once); inside a
    lockstep run's sharing a sample at a time seen before is the kept one, equal to a fresh
    reference's, and nothing can write into it; outside it (a node's own process) nothing is kept,
    and the last holder's exit drops what was."""
    from controller.types import shared_in_process

    plant = Pioneer3DXConfig()
    a = make_reference("pioneer3dx", plant, PathConfig(kind="figure8"))
    assert make_reference("pioneer3dx", Pioneer3DXConfig(), PathConfig(kind="figure8")) is a
    assert make_reference("pioneer3dx", plant, PathConfig(kind="figure8", speed_mps=0.2)) is not a
    fresh = WheelPathReference(PathConfig(kind="figure8"), plant.wheel_radius_m, plant.half_track_m)
    assert a.sample(3.3) is not a.sample(3.3)  # not sharing: computed each time
    with shared_in_process():
        s = a.sample(3.3)
        assert a.sample(3.3) is s and a.sample(3.3000001) is not s
        for name in ("q", "qd", "qdd"):
            assert np.array_equal(getattr(s, name), getattr(fresh.sample(3.3), name))
            with pytest.raises(ValueError):
                getattr(s, name)[0] = 0.0
        arm = make_reference("arm2", Arm2Config(), ArmTrajectoryConfig())
        assert arm.sample(0.5) is arm.sample(0.5) and not arm.sample(0.5).q.flags.writeable
    assert a.sample(3.3) is not s  # dropped when the sharing ended


def test_the_kept_reference_is_keyed_by_what_defines_it_and_the_oldest_goes_first() -> None:
    """A plant's payload or friction does not change its reference; its wheel geometry does. At most
    ``_REFERENCES_KEPT`` are kept, the least recently used dropped first."""
    from plant_emulator import reference as refmod

    base = Pioneer3DXConfig()
    a = make_reference("pioneer3dx", base, PathConfig(kind="circle"))
    heavier = base.model_copy(update={"payload_kg": base.payload_kg + 5.0})
    assert make_reference("pioneer3dx", heavier, PathConfig(kind="circle")) is a
    wider = base.model_copy(update={"half_track_m": base.half_track_m + 0.01})
    assert make_reference("pioneer3dx", wider, PathConfig(kind="circle")) is not a
    for i in range(refmod._REFERENCES_KEPT + 2):
        make_reference("pioneer3dx", base, PathConfig(kind="circle", speed_mps=0.1 + 0.01 * i))
        make_reference("pioneer3dx", base, PathConfig(kind="circle"))  # used again: kept
    assert len(refmod._REFERENCES) == refmod._REFERENCES_KEPT
    assert make_reference("pioneer3dx", base, PathConfig(kind="circle")) is a


def test_make_reference_from_many_threads_builds_and_evicts_without_error() -> None:
    """Threads (a Dask worker's sweep cells) building and evicting references at once, more
    configurations than are kept, switching every µs: no error, and no more than
    ``_REFERENCES_KEPT`` kept (without the lock an eviction met a key another thread had removed)."""
    import sys
    import threading

    from plant_emulator import reference as refmod

    errors: list[BaseException] = []
    barrier = threading.Barrier(8)
    paths = [PathConfig(kind="circle", speed_mps=0.1 + 0.01 * k) for k in range(3 * refmod._REFERENCES_KEPT)]
    plant = Pioneer3DXConfig()

    def work(i: int) -> None:
        try:
            barrier.wait()
            for k in range(400):
                make_reference("pioneer3dx", plant, paths[(k * (i + 1)) % len(paths)])
        except BaseException as exc:  # noqa: BLE001 - collected for the assertion
            errors.append(exc)

    before = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        threads = [threading.Thread(target=work, args=(i,)) for i in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
    finally:
        sys.setswitchinterval(before)
    assert not errors, errors[:3]
    assert all(not t.is_alive() for t in threads)
    assert len(refmod._REFERENCES) <= refmod._REFERENCES_KEPT
