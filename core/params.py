"""Manipulator description: typed, validated, loadable from TOML (its settings:
:mod:`core.settings`; the loader: :mod:`core.tables`; both re-exported here).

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
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from core.errors import ParameterError
from core.settings import (
    ControlSettings,
    InsertionStage,
    RigidLinkSettings,
    ShapeSensing,
    SimSettings,
)
from core.tables import (
    dataclass_from_table,
    finite,
    merge_tables,
    non_negative,
    positive,
    read_toml,
    tuple_from_list,
)

__all__ = [
    "PRESETS",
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
    "spatial",
    "testbed",
    "tuple_from_list",
]


@dataclass(frozen=True)
class TubeLayer:
    """One concentric layer of the backbone: a tube (or a wire when ``inner_diameter_mm`` = 0)."""

    outer_diameter_mm: float
    inner_diameter_mm: float
    youngs_modulus_MPa: float
    name: str = ""

    def __post_init__(self) -> None:
        positive("outer_diameter_mm", self.outer_diameter_mm)
        non_negative("inner_diameter_mm", self.inner_diameter_mm)
        positive("youngs_modulus_MPa", self.youngs_modulus_MPa)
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
        positive("offset_mm", self.offset_mm)
        finite("angle_deg", self.angle_deg)
        positive("stiffness_N_per_mm", self.stiffness_N_per_mm)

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
        positive("length_mm", self.length_mm)
        positive("guide_spacing_mm", self.guide_spacing_mm)
        if self.bending_stiffness_Nmm2 is not None:
            positive("bending_stiffness_Nmm2", self.bending_stiffness_Nmm2)


@dataclass(frozen=True)
class Fibre:
    """An optical fibre at ``radius_mm`` from the centre, ``angle_deg`` from body x (eq. 37 α)."""

    name: str
    radius_mm: float
    angle_deg: float

    def __post_init__(self) -> None:
        if not self.name:
            raise ParameterError("name", "must be a non-empty string")
        positive("radius_mm", self.radius_mm)
        finite("angle_deg", self.angle_deg)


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
    #: the gratings' own unstrained λ₀ as made (what a simulated fibre reflects at zero
    #: strain): kept from the first reference wavelengths when a tare replaces them, so the
    #: simulated testbed's physics does not move with the console's calibration; empty: the
    #: reference wavelengths
    unstrained_wavelengths_nm: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if len(self.stations_mm) < 1:
            raise ParameterError("stations_mm", "needs at least one station")
        for i, s in enumerate(self.stations_mm):
            positive(f"stations_mm[{i}]", s)
        if list(self.stations_mm) != sorted(set(self.stations_mm)):
            raise ParameterError("stations_mm", "must be strictly increasing")
        if len(self.fibres) < 3:
            raise ParameterError("fibres", f"need at least 3 fibres, got {len(self.fibres)}")
        names = [f.name for f in self.fibres]
        if len(set(names)) != len(names):
            raise ParameterError("fibres", f"names must be unique, got {names}")
        p_e = finite("photoelastic_coefficient", self.photoelastic_coefficient)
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
                positive(f"reference_wavelengths_nm[{i}]", w)
        if self.unstrained_wavelengths_nm:
            if len(self.unstrained_wavelengths_nm) != self.grating_count:
                raise ParameterError(
                    "unstrained_wavelengths_nm",
                    f"needs {self.grating_count} values, got {len(self.unstrained_wavelengths_nm)}",
                )
            for i, w in enumerate(self.unstrained_wavelengths_nm):
                positive(f"unstrained_wavelengths_nm[{i}]", w)
        if self.temperature_reference_nm is not None:
            positive("temperature_reference_nm", self.temperature_reference_nm)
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
        finite("thermal_sensitivity_per_K", self.thermal_sensitivity_per_K)
        for name in ("max_strain_ue", "max_residual_ue", "max_axial_deviation_ue", "noise_ue"):
            positive(name, getattr(self, name))

    def with_reference(self, reference_wavelengths_nm: tuple[float, ...]) -> FBGLayout:
        """New reference wavelengths (a tare), the unstrained ones kept from before."""
        own = self.unstrained_wavelengths_nm or self.reference_wavelengths_nm
        return replace(
            self,
            reference_wavelengths_nm=tuple(reference_wavelengths_nm),
            unstrained_wavelengths_nm=tuple(own),
        )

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
        nu = finite("poisson_ratio", self.poisson_ratio)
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

    def check_steerable(self) -> None:
        """What the loop steers today (its controller's x–z task, the planar FBG fit, the tip
        force estimate, the simulated testbed's loaded solve): a manipulator that bends in the
        x–z plane, each segment one antagonistic pair of tendons at 0° and 180° (the paper's
        testbed, Section V; eqs. 26–29 in closed form). ``ParameterError`` naming the first
        tendon that is not, with what would do. Other layouts (3 or 4 tendons around the
        backbone) load, show and solve their statics (``tendril config show``, ``shape``,
        ``validate``); steering them is not built yet."""
        for k, seg in enumerate(self.segments):
            where = f"segments[{k}].tendons"
            if len(seg.tendons) != 2:
                raise ParameterError(
                    where,
                    f"{len(seg.tendons)} tendons: the loop steers planar manipulators only "
                    "(one antagonistic pair per segment, at 0° and 180°); spatial layouts "
                    "(3 or 4 tendons per segment) are not steered yet",
                )
            sides = []
            for i, t in enumerate(seg.tendons):
                c, sn = math.cos(math.radians(t.angle_deg)), math.sin(math.radians(t.angle_deg))
                if abs(sn) > 1e-9:
                    raise ParameterError(
                        f"{where}[{i}].angle_deg",
                        f"{t.angle_deg:g}°: the loop steers planar manipulators only (tendons "
                        "at 0° or 180°, bending in x–z); out-of-plane tendons are not steered yet",
                    )
                sides.append(c > 0)
            if sides[0] == sides[1]:
                raise ParameterError(
                    f"{where}[1].angle_deg",
                    f"{seg.tendons[1].angle_deg:g}°: on the same side as tendons[0] "
                    f"({seg.tendons[0].angle_deg:g}°): an antagonistic pair is one at 0° and "
                    "one at 180°",
                )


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


def spatial() -> Manipulator:
    """A spatial manipulator (issue 30's preset): the testbed's two 80 mm segments, backbone,
    FBG array and insertion stage, with four tendons per segment at 0°, 90°, 180° and 270° at
    the testbed's offsets (7.5 and 6.0 mm). *Assumed*: the 90° and 270° tendons have the
    stiffnesses of the 0° and 180° ones (the paper's testbed has one pair per segment).
    It loads, shows and solves its statics; the loop does not steer it yet
    (:meth:`Manipulator.check_steerable`)."""
    base = testbed()

    def four(seg: Segment) -> Segment:
        t0, t180 = seg.tendons
        return replace(
            seg,
            tendons=(t0, replace(t0, angle_deg=90.0), t180, replace(t180, angle_deg=270.0)),
        )

    return replace(
        base,
        name="spatial (the testbed with four tendons per segment at 90°)",
        segments=tuple(four(s) for s in base.segments),
    )


#: the built-in manipulators a configuration builds on (its ``preset``; ``--preset``)
PRESETS = {"testbed": testbed, "spatial": spatial}


# ---------------------------------------------------------------------------------------------
# Loading from plain data (TOML / JSON): every unknown key and bad value is named by its path.


def _num(path: str, v: Any) -> float:
    return finite(path, v)


def manipulator_from_dict(data: Mapping[str, Any], base: Manipulator | None = None) -> Manipulator:
    """Build a :class:`Manipulator` from plain data; keys left out keep ``base``'s values.

    Tables merge key by key; lists (segments, tendons, fibres, stations) replace whole.
    """
    merged = merge_tables(base.to_dict() if base is not None else {}, dict(data))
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
                "unstrained_wavelengths_nm": lambda q, w: tuple_from_list(q, w, _num),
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
            "sensing": lambda q, v: dataclass_from_table(
                q,
                v,
                ShapeSensing,
                {"force_axial_zero_N": lambda q2, z: tuple_from_list(q2, z, _num)},
            ),
            "control": lambda q, v: dataclass_from_table(q, v, ControlSettings),
            "sim": lambda q, v: dataclass_from_table(q, v, SimSettings),
        },
    )


def manipulator_from_config(data: Mapping[str, Any]) -> Manipulator:
    """The manipulator of a configuration's tables. ``preset`` (one of :data:`PRESETS`,
    ``"testbed"`` by default) supplies every field not given; ``"none"`` requires them all."""
    data = dict(data)
    preset = data.pop("preset", "testbed")
    if preset == "none":
        return manipulator_from_dict(data, None)
    if not isinstance(preset, str) or preset not in PRESETS:
        known = ", ".join([*PRESETS, "none"])
        raise ParameterError("preset", f"unknown preset {preset!r} (known: {known})")
    return manipulator_from_dict(data, PRESETS[preset]())


def load_manipulator(path: str | Path) -> Manipulator:
    """Load a TOML file of manipulator tables (see :func:`manipulator_from_config`)."""
    return manipulator_from_config(read_toml(path))
