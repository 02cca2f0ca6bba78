"""Manipulator description: typed, validated, loadable from TOML.

Units: mm, N, N·mm, rad internally; angles are stored in degrees only where a field name says
``_deg`` (the cross-section angles of tendons and fibres, as a lab writes them down).

The built-in :func:`testbed` preset is the paper's Table I and Section V: two 80 mm segments, a
PEEK tube ϕ1.07/ϕ1.8 mm (E = 3.8 GPa) around a ϕ1.0 mm nitinol wire (E = 75 GPa), tendon offsets
7.5 and 6.0 mm, tendon stiffnesses 5.37/4.15 and 5.12/3.92 N/mm, one antagonistic pair per
segment, tendon guides every 16 mm, 12 FBGs as 3 fibres × 4 stations, and an insertion stage.

Values the paper does not give are marked *assumed* in :func:`testbed` (fibre radius, station arc
lengths, insertion range); a lab overrides them in its TOML file.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from core.errors import ParameterError

__all__ = [
    "ControlSettings",
    "FBGLayout",
    "Fibre",
    "InsertionStage",
    "Manipulator",
    "RigidLinkSettings",
    "Segment",
    "ShapeSensing",
    "SimSettings",
    "Tendon",
    "TubeLayer",
    "dataclass_from_table",
    "load_manipulator",
    "manipulator_from_config",
    "manipulator_from_dict",
    "read_toml",
    "testbed",
    "tuple_from_list",
]


def _finite(path: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParameterError(path, f"must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(path, f"must be finite, got {value!r}")
    return v


def _positive(path: str, value: Any) -> float:
    v = _finite(path, value)
    if v <= 0.0:
        raise ParameterError(path, f"must be > 0, got {value!r}")
    return v


def _non_negative(path: str, value: Any) -> float:
    v = _finite(path, value)
    if v < 0.0:
        raise ParameterError(path, f"must be >= 0, got {value!r}")
    return v


@dataclass(frozen=True)
class TubeLayer:
    """One concentric layer of the backbone: a tube (or a wire when ``inner_diameter_mm`` = 0)."""

    outer_diameter_mm: float
    inner_diameter_mm: float
    youngs_modulus_MPa: float
    name: str = ""

    def __post_init__(self) -> None:
        _positive("outer_diameter_mm", self.outer_diameter_mm)
        _non_negative("inner_diameter_mm", self.inner_diameter_mm)
        _positive("youngs_modulus_MPa", self.youngs_modulus_MPa)
        if self.inner_diameter_mm >= self.outer_diameter_mm:
            raise ParameterError(
                "inner_diameter_mm",
                f"must be smaller than outer_diameter_mm ({self.outer_diameter_mm}), "
                f"got {self.inner_diameter_mm}",
            )

    @property
    def second_moment_mm4(self) -> float:
        """Area moment of inertia I = π/64 (D⁴ − d⁴)."""
        return math.pi / 64.0 * (self.outer_diameter_mm**4 - self.inner_diameter_mm**4)

    @property
    def area_mm2(self) -> float:
        """Cross-section area π/4 (D² − d²)."""
        return math.pi / 4.0 * (self.outer_diameter_mm**2 - self.inner_diameter_mm**2)

    @property
    def bending_stiffness_Nmm2(self) -> float:
        """E·I of this layer (MPa = N/mm², so N·mm²)."""
        return self.youngs_modulus_MPa * self.second_moment_mm4


@dataclass(frozen=True)
class Tendon:
    """A tendon routed at ``offset_mm`` from the backbone, at ``angle_deg`` from body x.

    Its body-frame cross-section position is (d_x, d_y) = offset (cos α, sin α) (paper Fig. 6).
    """

    offset_mm: float
    angle_deg: float
    stiffness_N_per_mm: float

    def __post_init__(self) -> None:
        _positive("offset_mm", self.offset_mm)
        _finite("angle_deg", self.angle_deg)
        _positive("stiffness_N_per_mm", self.stiffness_N_per_mm)

    @property
    def position_mm(self) -> tuple[float, float]:
        """(d_x, d_y) in the body frame, mm."""
        a = math.radians(self.angle_deg)
        return (self.offset_mm * math.cos(a), self.offset_mm * math.sin(a))


@dataclass(frozen=True)
class Segment:
    """A bending segment: its length, its tendons (terminated at its distal end), its stiffness.

    ``bending_stiffness_Nmm2`` overrides the backbone's E·I for this segment when given.
    """

    length_mm: float
    tendons: tuple[Tendon, ...]
    guide_spacing_mm: float = 16.0
    bending_stiffness_Nmm2: float | None = None

    def __post_init__(self) -> None:
        _positive("length_mm", self.length_mm)
        _positive("guide_spacing_mm", self.guide_spacing_mm)
        if self.bending_stiffness_Nmm2 is not None:
            _positive("bending_stiffness_Nmm2", self.bending_stiffness_Nmm2)


@dataclass(frozen=True)
class Fibre:
    """An optical fibre at ``radius_mm`` from the centre, ``angle_deg`` from body x (eq. 37 α)."""

    name: str
    radius_mm: float
    angle_deg: float

    def __post_init__(self) -> None:
        if not self.name:
            raise ParameterError("name", "must be a non-empty string")
        _positive("radius_mm", self.radius_mm)
        _finite("angle_deg", self.angle_deg)


@dataclass(frozen=True)
class FBGLayout:
    """FBG array: every fibre carries one grating at each station (co-located sets, Fig. 7).

    Strain vectors are ordered station-major: station 1 fibres a, b, c, then station 2, …
    """

    stations_mm: tuple[float, ...]
    fibres: tuple[Fibre, ...]
    photoelastic_coefficient: float = 0.22
    #: λ₀ per grating (station-major); empty until tared or configured
    reference_wavelengths_nm: tuple[float, ...] = ()
    #: λ₀ of a strain-free temperature-reference grating, sent after the array's gratings
    temperature_reference_nm: float | None = None
    #: "reference" (needs ``temperature_reference_nm``), "common_mode" (subtract each station's
    #: mean strain: removes temperature *and* the axial-force signal ε₀) or "none"
    temperature_compensation: str = "none"
    #: (1/λ) dλ/dT of a bare grating, 1/K (≈ 10 pm/K at 1550 nm)
    thermal_sensitivity_per_K: float = 6.45e-6
    #: |strain| beyond which a grating counts as saturated or broken, µε
    max_strain_ue: float = 20000.0
    #: rms misfit of a station's strain fit (needs ≥ 4 fibres) beyond which it is dropped, µε
    max_residual_ue: float = 100.0
    #: |ε₀ − median ε₀ of the other stations| beyond which a station is dropped, µε
    max_axial_deviation_ue: float = 1000.0
    #: strain noise rms assumed for weights and covariances, µε
    noise_ue: float = 10.0

    def __post_init__(self) -> None:
        if len(self.stations_mm) < 1:
            raise ParameterError("stations_mm", "needs at least one station")
        for i, s in enumerate(self.stations_mm):
            _positive(f"stations_mm[{i}]", s)
        if list(self.stations_mm) != sorted(set(self.stations_mm)):
            raise ParameterError("stations_mm", "must be strictly increasing")
        if len(self.fibres) < 3:
            raise ParameterError("fibres", f"need at least 3 fibres, got {len(self.fibres)}")
        names = [f.name for f in self.fibres]
        if len(set(names)) != len(names):
            raise ParameterError("fibres", f"names must be unique, got {names}")
        p_e = _finite("photoelastic_coefficient", self.photoelastic_coefficient)
        if not 0.0 <= p_e < 1.0:
            raise ParameterError("photoelastic_coefficient", f"must be in [0, 1), got {p_e}")
        if self.reference_wavelengths_nm:
            if len(self.reference_wavelengths_nm) != self.grating_count:
                raise ParameterError(
                    "reference_wavelengths_nm",
                    f"needs {self.grating_count} values (stations × fibres), "
                    f"got {len(self.reference_wavelengths_nm)}",
                )
            for i, w in enumerate(self.reference_wavelengths_nm):
                _positive(f"reference_wavelengths_nm[{i}]", w)
        if self.temperature_reference_nm is not None:
            _positive("temperature_reference_nm", self.temperature_reference_nm)
        modes = ("reference", "common_mode", "none")
        if self.temperature_compensation not in modes:
            raise ParameterError(
                "temperature_compensation",
                f"must be one of {', '.join(modes)}, got {self.temperature_compensation!r}",
            )
        if self.temperature_compensation == "reference" and self.temperature_reference_nm is None:
            raise ParameterError(
                "temperature_compensation",
                '"reference" needs temperature_reference_nm (the strain-free grating\'s λ₀)',
            )
        _finite("thermal_sensitivity_per_K", self.thermal_sensitivity_per_K)
        for name in ("max_strain_ue", "max_residual_ue", "max_axial_deviation_ue", "noise_ue"):
            _positive(name, getattr(self, name))

    @property
    def grating_count(self) -> int:
        """Gratings of the shape-sensing array (stations × fibres)."""
        return len(self.stations_mm) * len(self.fibres)

    @property
    def wavelength_count(self) -> int:
        """Wavelengths per interrogator sample: the array, plus the temperature reference."""
        return self.grating_count + (self.temperature_reference_nm is not None)

    @property
    def strain_order(self) -> tuple[str, ...]:
        """Labels of the strain vector, station-major: ``s1a, s1b, s1c, s2a, …``."""
        return tuple(f"s{i + 1}{f.name}" for i in range(len(self.stations_mm)) for f in self.fibres)


@dataclass(frozen=True)
class ControlSettings:
    """Steering controller (§III-A, eqs. 15–20, 41) and tendon actuation (§III-B)."""

    #: loop rate of the controller, Hz
    rate_hz: float = 100.0
    #: tracking gain K of eq. (16), 1/s. The paper's "unit gains" read as K = 1/s give a
    #: 1 s time constant, too slow for the friction transients (README: Gain); 50/s
    #: (K·Δt = 0.5 at 100 Hz) kept 38 of 38 random drawn paths within the paper's closed-loop
    #: error where 30/s kept 36 (tendril bench steering, seed 2)
    gain_per_s: float = 50.0
    #: largest DLS damping λ, reached as the smallest singular value → 0 (the Jacobian's units:
    #: mm/mm for insertion, mm/rad for bends; the insertion column alone has σ = 1)
    damping_max: float = 0.5
    #: singular value below which the damping starts to rise
    singular_threshold: float = 0.5
    #: obstacle avoidance of eq. (41): maximum critical-point speed v_m, mm/s
    avoidance_speed_mm_per_s: float = 500.0
    #: obstacle avoidance of eq. (41): threshold distance ε, mm
    avoidance_distance_mm: float = 5.0
    #: range of each segment's bend angle, ±deg
    max_bend_deg: float = 90.0
    #: rate limit of each bend angle, deg/s
    max_bend_rate_deg_per_s: float = 60.0
    #: the controller's soft range: the joint-velocity bounds of the saturation in the null
    #: space (SNS) close at max_bend_deg − this margin, on the *measured* bends in closed loop
    bend_soft_margin_deg: float = 3.0
    #: braking time toward a soft limit: a joint's velocity bound is (limit − q) / this, s
    limit_braking_s: float = 0.15
    #: closed loop: largest offset of the commanded bend from the measured one (the friction
    #: compensation the loop may build up; anti-windup beyond it), deg
    max_command_offset_deg: float = 45.0
    #: closed loop at rest (the dwells): tracking errors below this are held, not corrected
    #: (a correction reverses a tendon; its friction turning over jolts the shape), mm
    rest_deadband_mm: float = 0.15
    #: the controller's joint metric: 1 rad of bend counts as this many mm of insertion in
    #: the minimum-norm solutions (the stage moves the tip along z without friction), mm
    insertion_weight_mm: float = 80.0
    #: gain of the null-space attraction toward the planned joints (core/planner.py), 1/s
    plan_gain_per_s: float = 5.0
    #: without a plan: gain of the null-space pull of the bends toward straight, 1/s
    limit_gain_per_s: float = 1.0
    #: below this distance to an obstacle, not approaching it takes priority over tracking, mm
    avoidance_priority_mm: float = 1.0
    #: contact interlock: the fed-back backbone this close to an obstacle stops the run, mm
    min_clearance_mm: float = 0.0
    #: a path whose previewed max tracking error exceeds this is refused, mm
    preview_max_error_mm: float = 2.0
    #: antagonistic pretension of every tendon, N
    pretension_N: float = 3.0
    #: largest tendon tension allowed, N
    max_tension_N: float = 30.0
    #: fastest reference speed a scenario may ask for, mm/s
    max_reference_speed_mm_per_s: float = 20.0
    #: links of the controller's rigid-link model (paper: 20)
    links: int = 20

    def __post_init__(self) -> None:
        for name in (
            "rate_hz",
            "gain_per_s",
            "damping_max",
            "singular_threshold",
            "avoidance_speed_mm_per_s",
            "avoidance_distance_mm",
            "max_bend_deg",
            "max_bend_rate_deg_per_s",
            "max_tension_N",
            "max_reference_speed_mm_per_s",
            "limit_braking_s",
            "max_command_offset_deg",
            "insertion_weight_mm",
            "preview_max_error_mm",
        ):
            _positive(name, getattr(self, name))
        for name in (
            "bend_soft_margin_deg",
            "plan_gain_per_s",
            "limit_gain_per_s",
            "avoidance_priority_mm",
            "min_clearance_mm",
            "rest_deadband_mm",
        ):
            _non_negative(name, getattr(self, name))
        if self.bend_soft_margin_deg >= self.max_bend_deg:
            raise ParameterError("bend_soft_margin_deg", "must be below max_bend_deg")
        _non_negative("pretension_N", self.pretension_N)
        if self.pretension_N >= self.max_tension_N:
            raise ParameterError("pretension_N", "must be below max_tension_N")
        if self.gain_per_s > self.rate_hz:
            raise ParameterError(
                "gain_per_s",
                f"{self.gain_per_s:g}/s exceeds rate_hz ({self.rate_hz:g}): K·Δt above 1 "
                "overshoots every tick (and is unstable above 2)",
            )
        if isinstance(self.links, bool) or not isinstance(self.links, int) or self.links < 2:
            raise ParameterError("links", f"must be an integer >= 2, got {self.links!r}")


@dataclass(frozen=True)
class SimSettings:
    """The simulated testbed's physics (drivers/sim): what differs from the controller's model.

    Calibrated (see README) so that the §VI-B validation run shows the paper's open-loop
    errors and a manipulator at rest shows the paper's FBG jitter.
    """

    #: tendon–guide friction coefficient µ of the capstan law T₂ = T₁ e^(−µβ)
    friction_coefficient: float = 0.56
    #: wrap angle of each tendon's routing from its motor into the base (pulleys, sheath), deg
    entry_wrap_deg: float = 110.0
    #: free tendon length from the motor to the base (its stretch carries the motor tension), mm
    routing_length_mm: float = 300.0
    #: motor travel over which the friction reverses (Dahl model), mm
    friction_reversal_mm: float = 6.0
    #: true tendon stiffness relative to the configured one
    tendon_stiffness_scale: float = 1.0
    #: FBG strain noise rms, µε
    fbg_noise_ue: float = 2.6
    #: FBG strain bias per grating, rms over gratings (fixed per run), µε
    fbg_bias_ue: float = 0.0

    def __post_init__(self) -> None:
        _non_negative("friction_coefficient", self.friction_coefficient)
        _non_negative("entry_wrap_deg", self.entry_wrap_deg)
        _non_negative("routing_length_mm", self.routing_length_mm)
        _positive("friction_reversal_mm", self.friction_reversal_mm)
        _positive("tendon_stiffness_scale", self.tendon_stiffness_scale)
        _non_negative("fbg_noise_ue", self.fbg_noise_ue)
        _non_negative("fbg_bias_ue", self.fbg_bias_ue)


@dataclass(frozen=True)
class ShapeSensing:
    """How FBG strains become a shape and a tip force (§IV and beyond)."""

    #: curvature interpolation of the interp method: "segment", "linear" or "cubic"
    interpolation: str = "segment"
    #: integration step along the backbone, mm (segment ends are always nodes)
    step_mm: float = 2.0
    #: links per segment of the rigid-link chain the model method fits
    model_links_per_segment: int = 20
    #: prior σ of the fitted segment-end moments (regularisation), N·mm
    moment_prior_Nmm: float = 1000.0
    #: prior σ of the fitted tip force, N
    force_prior_N: float = 1.0
    #: fit only in-plane (x–z) loads: one moment per segment, tip force (x, z)
    model_planar: bool = False

    def __post_init__(self) -> None:
        kinds = ("segment", "linear", "cubic")
        if self.interpolation not in kinds:
            raise ParameterError(
                "interpolation", f"must be one of {', '.join(kinds)}, got {self.interpolation!r}"
            )
        _positive("step_mm", self.step_mm)
        n = self.model_links_per_segment
        if isinstance(n, bool) or not isinstance(n, int) or n < 2:
            raise ParameterError("model_links_per_segment", f"must be an integer >= 2, got {n!r}")
        _positive("moment_prior_Nmm", self.moment_prior_Nmm)
        _positive("force_prior_N", self.force_prior_N)
        if not isinstance(self.model_planar, bool):
            raise ParameterError(
                "model_planar", f"must be true or false, got {self.model_planar!r}"
            )


@dataclass(frozen=True)
class InsertionStage:
    """Linear stage moving the manipulator base along z (joint q1 of §VI-C)."""

    min_mm: float = 0.0
    max_mm: float = 100.0
    max_speed_mm_per_s: float = 20.0

    def __post_init__(self) -> None:
        _finite("min_mm", self.min_mm)
        _finite("max_mm", self.max_mm)
        _positive("max_speed_mm_per_s", self.max_speed_mm_per_s)
        if self.max_mm <= self.min_mm:
            raise ParameterError("max_mm", f"must exceed min_mm ({self.min_mm})")


@dataclass(frozen=True)
class RigidLinkSettings:
    """Discretisation and solver settings of the rigid-link model (§II)."""

    links_per_segment: int = 10
    tolerance_rad: float = 1e-8
    max_iterations: int = 50

    def __post_init__(self) -> None:
        if isinstance(self.links_per_segment, bool) or not isinstance(self.links_per_segment, int):
            raise ParameterError("links_per_segment", "must be an integer")
        if self.links_per_segment < 1:
            raise ParameterError("links_per_segment", f"must be >= 1, got {self.links_per_segment}")
        _positive("tolerance_rad", self.tolerance_rad)
        if self.max_iterations < 1:
            raise ParameterError("max_iterations", "must be >= 1")


@dataclass(frozen=True)
class Manipulator:
    """The whole manipulator: segments from base to tip, backbone layers, FBG array, stage."""

    name: str
    segments: tuple[Segment, ...]
    backbone: tuple[TubeLayer, ...]
    fbg: FBGLayout
    insertion: InsertionStage = field(default_factory=InsertionStage)
    rigid_link: RigidLinkSettings = field(default_factory=RigidLinkSettings)
    poisson_ratio: float = 0.35
    sensing: ShapeSensing = field(default_factory=ShapeSensing)
    control: ControlSettings = field(default_factory=ControlSettings)
    sim: SimSettings = field(default_factory=SimSettings)

    def __post_init__(self) -> None:
        if not self.segments:
            raise ParameterError("segments", "needs at least one segment")
        if not self.backbone and any(s.bending_stiffness_Nmm2 is None for s in self.segments):
            raise ParameterError(
                "backbone", "needs at least one layer unless every segment gives its stiffness"
            )
        nu = _finite("poisson_ratio", self.poisson_ratio)
        if not 0.0 <= nu < 0.5:
            raise ParameterError("poisson_ratio", f"must be in [0, 0.5), got {nu}")
        if self.fbg.stations_mm[-1] > self.length_mm:
            raise ParameterError(
                "fbg.stations_mm",
                f"station at {self.fbg.stations_mm[-1]} mm lies beyond the tip "
                f"({self.length_mm} mm)",
            )

    @property
    def length_mm(self) -> float:
        """Total backbone length L."""
        return float(sum(s.length_mm for s in self.segments))

    @property
    def segment_ends_mm(self) -> tuple[float, ...]:
        """Arc length of each segment's distal end (where its tendons terminate)."""
        ends: list[float] = []
        acc = 0.0
        for s in self.segments:
            acc += s.length_mm
            ends.append(acc)
        return tuple(ends)

    @property
    def backbone_bending_stiffness_Nmm2(self) -> float:
        """E·I of the composite backbone: layers bend together, so their E·I add."""
        return float(sum(layer.bending_stiffness_Nmm2 for layer in self.backbone))

    @property
    def backbone_axial_stiffness_N(self) -> float:
        """E·A of the composite backbone (used for axial force from ε₀, §VI-D)."""
        return float(sum(layer.youngs_modulus_MPa * layer.area_mm2 for layer in self.backbone))

    def segment_bending_stiffness_Nmm2(self) -> tuple[float, ...]:
        """E·I per segment (the segment's own value or the backbone's)."""
        ei = self.backbone_bending_stiffness_Nmm2 if self.backbone else 0.0
        return tuple(
            s.bending_stiffness_Nmm2 if s.bending_stiffness_Nmm2 is not None else ei
            for s in self.segments
        )

    @property
    def default_links(self) -> int:
        return self.rigid_link.links_per_segment * len(self.segments)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able description (the shape ``tendril config show --json`` prints)."""
        d = asdict(self)
        d["length_mm"] = self.length_mm
        d["bending_stiffness_Nmm2"] = self.backbone_bending_stiffness_Nmm2
        d["axial_stiffness_N"] = self.backbone_axial_stiffness_N
        d["fbg"]["strain_order"] = list(self.fbg.strain_order)
        return d

    def with_links_per_segment(self, n: int) -> Manipulator:
        return replace(self, rigid_link=replace(self.rigid_link, links_per_segment=n))


def testbed() -> Manipulator:
    """The paper's testbed (Table I, Section V); *assumed* values are marked below."""
    peek = TubeLayer(1.8, 1.07, 3800.0, "PEEK tube")
    nitinol = TubeLayer(1.0, 0.0, 75000.0, "nitinol wire")
    seg1 = Segment(
        80.0,
        (Tendon(7.5, 0.0, 5.37), Tendon(7.5, 180.0, 4.15)),
        guide_spacing_mm=16.0,
    )
    seg2 = Segment(
        80.0,
        (Tendon(6.0, 0.0, 5.12), Tendon(6.0, 180.0, 3.92)),
        guide_spacing_mm=16.0,
    )
    fbg = FBGLayout(
        # assumed: two stations per segment, centred in each half of the segment
        stations_mm=(20.0, 60.0, 100.0, 140.0),
        # assumed: fibres glued in grooves of the ϕ1.0 mm wire, cores 0.45 mm off-centre, 120° apart
        fibres=(Fibre("a", 0.45, 0.0), Fibre("b", 0.45, 120.0), Fibre("c", 0.45, 240.0)),
        photoelastic_coefficient=0.22,
        # assumed: a 10 nm band per station; fibres on separate channels, 0.5 nm apart
        reference_wavelengths_nm=tuple(
            1530.0 + 10.0 * station + 0.5 * fibre for station in range(4) for fibre in range(3)
        ),
    )
    return Manipulator(
        name="testbed (Roesthuis & Misra 2016, Table I)",
        segments=(seg1, seg2),
        backbone=(peek, nitinol),
        fbg=fbg,
        insertion=InsertionStage(0.0, 100.0, 20.0),  # assumed range
        rigid_link=RigidLinkSettings(links_per_segment=10),
    )


# ---------------------------------------------------------------------------------------------
# Loading from plain data (TOML / JSON): every unknown key and bad value is named by its path.


def dataclass_from_table(
    path: str, data: Any, cls: type, converters: Mapping[str, Any] | None = None
) -> Any:
    """``cls(**data)`` with every unknown key and bad value named by its dotted ``path``;
    ``converters`` build nested fields (``converters[key](path.key, value)``)."""
    if not isinstance(data, Mapping):
        raise ParameterError(path, f"must be a table, got {type(data).__name__}")
    names = {f.name for f in fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ParameterError(
            f"{path}.{sorted(unknown)[0]}" if path else sorted(unknown)[0],
            f"unknown field (known: {', '.join(sorted(names))})",
        )
    kwargs: dict[str, Any] = {}
    for k, v in data.items():
        sub = f"{path}.{k}" if path else k
        conv = (converters or {}).get(k)
        kwargs[k] = conv(sub, v) if conv else v
    try:
        return cls(**kwargs)
    except ParameterError as e:
        raise ParameterError(
            f"{path}.{e.field}" if path else e.field, str(e).split(": ", 1)[1]
        ) from e
    except TypeError as e:
        raise ParameterError(path or cls.__name__, str(e)) from e


def tuple_from_list(path: str, value: Any, item: Any) -> tuple[Any, ...]:
    """A TOML/JSON list as a tuple, each element built by ``item(path[i], element)``."""
    if isinstance(value, str | bytes) or not isinstance(value, Sequence):
        raise ParameterError(path, f"must be a list, got {type(value).__name__}")
    return tuple(item(f"{path}[{i}]", v) for i, v in enumerate(value))


def _num(path: str, v: Any) -> float:
    return _finite(path, v)


def manipulator_from_dict(data: Mapping[str, Any], base: Manipulator | None = None) -> Manipulator:
    """Build a :class:`Manipulator` from plain data; keys left out keep ``base``'s values.

    Tables merge key by key; lists (segments, tendons, fibres, stations) replace whole.
    """
    merged = _merge(base.to_dict() if base is not None else {}, dict(data))
    for derived in ("length_mm", "bending_stiffness_Nmm2", "axial_stiffness_N"):
        merged.pop(derived, None)
    if isinstance(merged.get("fbg"), dict):
        fbg_data = merged["fbg"] = dict(merged["fbg"])
        fbg_data.pop("strain_order", None)
        given = data.get("fbg")
        if (
            isinstance(given, Mapping)
            and "reference_wavelengths_nm" not in given
            and isinstance(fbg_data.get("stations_mm"), Sequence)
            and isinstance(fbg_data.get("fibres"), Sequence)
        ):
            # A new array layout invalidates the base's λ₀ (they were for other gratings).
            count = len(fbg_data["stations_mm"]) * len(fbg_data["fibres"])
            if len(fbg_data.get("reference_wavelengths_nm", ())) not in (0, count):
                fbg_data["reference_wavelengths_nm"] = []

    def tendon(p: str, v: Any) -> Tendon:
        return dataclass_from_table(p, v, Tendon)  # type: ignore[no-any-return]

    def segment(p: str, v: Any) -> Segment:
        tendons = {"tendons": lambda q, t: tuple_from_list(q, t, tendon)}
        return dataclass_from_table(p, v, Segment, tendons)  # type: ignore[no-any-return]

    def layer(p: str, v: Any) -> TubeLayer:
        return dataclass_from_table(p, v, TubeLayer)  # type: ignore[no-any-return]

    def fibre(p: str, v: Any) -> Fibre:
        return dataclass_from_table(p, v, Fibre)  # type: ignore[no-any-return]

    def fbg(p: str, v: Any) -> FBGLayout:
        return dataclass_from_table(  # type: ignore[no-any-return]
            p,
            v,
            FBGLayout,
            {
                "stations_mm": lambda q, s: tuple_from_list(q, s, _num),
                "fibres": lambda q, f: tuple_from_list(q, f, fibre),
                "reference_wavelengths_nm": lambda q, w: tuple_from_list(q, w, _num),
            },
        )

    return dataclass_from_table(  # type: ignore[no-any-return]
        "",
        merged,
        Manipulator,
        {
            "segments": lambda q, s: tuple_from_list(q, s, segment),
            "backbone": lambda q, b: tuple_from_list(q, b, layer),
            "fbg": fbg,
            "insertion": lambda q, v: dataclass_from_table(q, v, InsertionStage),
            "rigid_link": lambda q, v: dataclass_from_table(q, v, RigidLinkSettings),
            "sensing": lambda q, v: dataclass_from_table(q, v, ShapeSensing),
            "control": lambda q, v: dataclass_from_table(q, v, ControlSettings),
            "sim": lambda q, v: dataclass_from_table(q, v, SimSettings),
        },
    )


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def read_toml(path: str | Path) -> dict[str, Any]:
    """The tables of a TOML file; unreadable or invalid files are a :class:`ParameterError`
    naming the file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ParameterError(str(p), f"cannot read: {e.strerror}") from e
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ParameterError(str(p), f"invalid TOML: {e}") from e


def manipulator_from_config(data: Mapping[str, Any]) -> Manipulator:
    """The manipulator of a configuration's tables. ``preset = "testbed"`` (the default)
    supplies every field not given; ``"none"`` requires them all."""
    data = dict(data)
    preset = data.pop("preset", "testbed")
    if preset == "testbed":
        base: Manipulator | None = testbed()
    elif preset == "none":
        base = None
    else:
        raise ParameterError("preset", f"unknown preset {preset!r} (known: testbed, none)")
    return manipulator_from_dict(data, base)


def load_manipulator(path: str | Path) -> Manipulator:
    """Load a TOML file of manipulator tables (see :func:`manipulator_from_config`)."""
    return manipulator_from_config(read_toml(path))
