"""Frozen, validated configs of the emulated plants and their reference trajectories.

Pioneer-3 DX values and their sources are in DESIGN.md §6 and in the README; each field says
its unit. Everything here can be overridden from a scenario TOML file.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import ConfigDict, Field

from controller.types import ValidatedModel

_FROZEN = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
"""allow_inf_nan=False: every physical parameter is a finite number (an inf payload or friction passed before)."""

_Positive = Annotated[float, Field(gt=0.0)]
_NonNegative = Annotated[float, Field(ge=0.0)]


class FrictionConfig(ValidatedModel):
    """Per-wheel (per-joint) friction torque: viscous·q̇ + coulomb·tanh(q̇/smoothing)."""

    model_config = _FROZEN

    viscous_nms_per_rad: float = Field(0.05, ge=0.0, description="viscous coefficient, N·m·s/rad")
    coulomb_nm: float = Field(0.1, ge=0.0, description="Coulomb friction level, N·m")
    smoothing_rad_s: float = Field(0.01, gt=0.0, description="tanh smoothing speed of the Coulomb term, rad/s")


class DisturbanceConfig(ValidatedModel):
    """Bounded external disturbance torque per axis: a sum of sinusoids with seeded phases.

    d_i(t) = amplitude_nm · Σ_k w_k sin(2π f_k t + φ_{i,k}), Σ w_k = 1, so |d_i| <= amplitude_nm.
    """

    model_config = _FROZEN

    amplitude_nm: float = Field(0.3, ge=0.0, description="bound on |disturbance| per axis, N·m")
    frequencies_hz: list[float] = Field([0.2, 0.7, 1.9], description="component frequencies, Hz")


class Pioneer3DXConfig(ValidatedModel):
    """Pioneer-3 DX in wheel coordinates q = [θ_R, θ_L] (DESIGN §6).

    Defaults: wheel radius 0.0975 m and axle track 0.33 m (Webots P3-DX proto); total mass 9 kg
    (Webots docs) split as 8 kg body + 2 × 0.5 kg wheels; body yaw inertia from a 0.45 × 0.38 m
    box; CoM offset d = 0.05 m ahead of the axle (assumed); 500-tick motor encoder × 38.3 gear
    (Pioneer docs) = 19150 ticks per wheel revolution; torque limit is our choice.
    """

    model_config = _FROZEN

    wheel_radius_m: float = Field(0.0975, gt=0.0, description="R, m")
    half_track_m: float = Field(0.165, gt=0.0, description="L, half the axle track, m")
    body_mass_kg: float = Field(8.0, gt=0.0, description="m_c, kg (without payload)")
    wheel_mass_kg: float = Field(0.5, gt=0.0, description="m_w, kg each")
    body_inertia_kgm2: float = Field(0.231, gt=0.0, description="I_c about the vertical axis through the CoM, kg·m²")
    com_offset_m: float = Field(0.05, description="d, CoM ahead of the axle midpoint, m")
    payload_kg: float = Field(0.0, ge=0.0, description="payload mass, kg (unknown to the controller)")
    payload_offset_m: float = Field(0.10, description="payload position ahead of the axle midpoint, m")
    payload_radius_m: float = Field(0.12, ge=0.0, description="payload modelled as a disc of this radius, m")
    friction: FrictionConfig = FrictionConfig()
    disturbance: DisturbanceConfig = DisturbanceConfig()
    torque_limit_nm: float = Field(6.0, gt=0.0, description="actuator saturation per wheel, N·m")
    ticks_per_rev: int = Field(19150, ge=1, description="encoder ticks per wheel revolution")
    substep_s: float = Field(0.0005, gt=0.0, description="RK4 integration step (<= sampling interval), s")


class Arm2Config(ValidatedModel):
    """Planar 2-link arm in a vertical plane (point masses at link ends plus link inertias)."""

    model_config = _FROZEN

    link_lengths_m: tuple[_Positive, _Positive] = Field((0.5, 0.4), description="l_1, l_2, m (> 0)")
    link_masses_kg: tuple[_Positive, _Positive] = Field((2.0, 1.5), description="m_1, m_2 at the link ends, kg (> 0)")
    link_inertias_kgm2: tuple[_NonNegative, _NonNegative] = Field(
        (0.04, 0.02), description="I_1, I_2 about the link ends, kg·m² (>= 0: point masses)")
    gravity_mps2: float = Field(9.81, ge=0.0)
    payload_kg: float = Field(0.0, ge=0.0, description="point mass at the end effector, kg")
    friction: FrictionConfig = FrictionConfig()
    disturbance: DisturbanceConfig = DisturbanceConfig()
    torque_limit_nm: float = Field(80.0, gt=0.0, description="actuator saturation per joint, N·m")
    ticks_per_rev: int = Field(4096 * 50, ge=1, description="encoder ticks per joint revolution")
    substep_s: float = Field(0.0005, gt=0.0, description="RK4 integration step, s")


class PathConfig(ValidatedModel):
    """Task-space path for the WMR, followed at speed_mps after a smooth start of ramp_s.

    circle: radius_m, starting at the origin heading +x, turning left; figure8: a lemniscate of
    Gerono with half-width size_m; line: straight along +x. Wheel references follow from
    θ̇_{R,L} = (v_d ± L ω_d)/R.
    """

    model_config = _FROZEN

    kind: Literal["circle", "figure8", "line"] = "figure8"
    speed_mps: float = Field(0.4, gt=0.0, description="nominal path speed after the ramp, m/s")
    radius_m: float = Field(1.0, gt=0.0, description="circle radius, m")
    size_m: float = Field(1.5, gt=0.0, description="figure-eight half-width, m")
    ramp_s: float = Field(2.0, gt=0.0, description="smooth start (quintic speed ramp) duration, s")


class ArmTrajectoryConfig(ValidatedModel):
    """Joint-space reference for the arm: q0 + amplitude·sin(2π f t), faded in over ramp_s."""

    model_config = _FROZEN

    q0_rad: tuple[float, float] = (0.3, 0.5)
    amplitude_rad: tuple[float, float] = (0.5, 0.4)
    frequency_hz: tuple[float, float] = (0.25, 0.35)
    ramp_s: float = Field(1.0, gt=0.0)
