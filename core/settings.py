"""The manipulator's settings apart from its description: the controller (§VI), the shape
sensing (§IV), the rigid-link discretisation (§II), the insertion stage, and the simulated
testbed's physics (the ``[sim]`` table: a manipulator's configuration carries it, so that one
file describes a simulated run whole)."""

from __future__ import annotations

from dataclasses import dataclass

from core.errors import ParameterError
from core.tables import finite, non_negative, positive

__all__ = ["ControlSettings", "InsertionStage", "RigidLinkSettings", "ShapeSensing", "SimSettings"]


@dataclass(frozen=True)
class ControlSettings:
    """Steering controller (§III-A, eqs. 15–20, 41) and tendon actuation (§III-B)."""

    #: loop rate of the controller, Hz
    rate_hz: float = 100.0
    #: tracking gain K of eq. (16), 1/s. The paper's "unit gains" read as K = 1/s give a
    #: 1 s time constant, too slow for the friction transients (docs/measurements.md: Gain); 50/s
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
    #: Apply also previews the run on the simulated testbed's physics (its tendon friction,
    #: the ``sim`` calibration; drivers/sim/closed_loop.py), which predicts the friction's jolts
    #: the model preview cannot; 1–3 s for a 20 s path
    preview_on_testbed: bool = True
    #: antagonistic pretension of every tendon, N
    pretension_N: float = 3.0
    #: largest tendon tension allowed, N (the model's tensions are clipped at it, and a tendon
    #: *measured* at it is pulled no further)
    max_tension_N: float = 30.0
    #: a tendon *measured* above max_tension_N + this stops a run (set-points held); with the
    #: drives enabled and the pose held it is relaxed toward pretension until it reads
    #: max_tension_N again, N
    tension_margin_N: float = 1.0
    #: Home and a tare are taken only when every segment's bend read off the FBG shape is
    #: within ±this of straight; Straighten brings the FBG bends within half of it, deg
    straight_bound_deg: float = 2.0
    #: a tip-force estimate (core/force.py, filtered) above this stops a run, set-points held
    #: to back out of the contact, N
    max_tip_force_N: float = 0.5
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
            "max_tip_force_N",
            "straight_bound_deg",
            "max_reference_speed_mm_per_s",
            "limit_braking_s",
            "max_command_offset_deg",
            "insertion_weight_mm",
            "preview_max_error_mm",
        ):
            positive(name, getattr(self, name))
        for name in (
            "bend_soft_margin_deg",
            "plan_gain_per_s",
            "limit_gain_per_s",
            "avoidance_priority_mm",
            "min_clearance_mm",
            "rest_deadband_mm",
            "tension_margin_N",
        ):
            non_negative(name, getattr(self, name))
        if self.bend_soft_margin_deg >= self.max_bend_deg:
            raise ParameterError("bend_soft_margin_deg", "must be below max_bend_deg")
        non_negative("pretension_N", self.pretension_N)
        if self.pretension_N >= self.max_tension_N:
            raise ParameterError("pretension_N", "must be below max_tension_N")
        if self.gain_per_s > self.rate_hz:
            raise ParameterError(
                "gain_per_s",
                f"{self.gain_per_s:g}/s exceeds rate_hz ({self.rate_hz:g}): K·Δt above 1 "
                "overshoots every tick (and is unstable above 2)",
            )
        if not isinstance(self.preview_on_testbed, bool):
            raise ParameterError(
                "preview_on_testbed", f"must be true or false, got {self.preview_on_testbed!r}"
            )
        if isinstance(self.links, bool) or not isinstance(self.links, int) or self.links < 2:
            raise ParameterError("links", f"must be an integer >= 2, got {self.links!r}")


FRICTION_MODELS = ("distributed", "lumped")


@dataclass(frozen=True)
class SimSettings:
    """The simulated testbed's physics (drivers/sim): what differs from the controller's model.

    Calibrated (docs/measurements.md, "Calibration") so that the §VI-B validation run shows
    the paper's open-loop errors and a manipulator at rest shows the paper's FBG jitter.
    """

    #: tendon–guide friction coefficient µ of the capstan law T₂ = T₁ e^(−µβ)
    friction_coefficient: float = 0.56
    #: wrap angle of each tendon's routing from its motor into the base (pulleys, sheath), deg
    entry_wrap_deg: float = 110.0
    #: free tendon length from the motor to the base (its stretch carries the motor tension), mm
    routing_length_mm: float = 300.0
    #: how the guides' friction remembers the motion: "lumped" (one Dahl slip state per tendon
    #: for every guide at once: the calibration above) or "distributed" (each guide sticks or
    #: slips on its own, Coulomb, the tension profile kept between ticks: Kaneko's
    #: tendon-sheath model; calibrated with friction_coefficient 0.60 and routing_length_mm
    #: 100, docs/measurements.md "Friction models")
    friction_model: str = "lumped"
    #: motor travel over which the friction reverses (Dahl model, "lumped" only), mm
    friction_reversal_mm: float = 6.0
    #: true tendon stiffness relative to the configured one
    tendon_stiffness_scale: float = 1.0
    #: FBG strain noise rms, µε
    fbg_noise_ue: float = 2.6
    #: FBG strain bias per grating, rms over gratings (fixed per run), µε
    fbg_bias_ue: float = 0.0

    def __post_init__(self) -> None:
        non_negative("friction_coefficient", self.friction_coefficient)
        non_negative("entry_wrap_deg", self.entry_wrap_deg)
        non_negative("routing_length_mm", self.routing_length_mm)
        positive("friction_reversal_mm", self.friction_reversal_mm)
        if self.friction_model not in FRICTION_MODELS:
            raise ParameterError(
                "friction_model",
                f"must be one of {', '.join(FRICTION_MODELS)}, got {self.friction_model!r}",
            )
        positive("tendon_stiffness_scale", self.tendon_stiffness_scale)
        non_negative("fbg_noise_ue", self.fbg_noise_ue)
        non_negative("fbg_bias_ue", self.fbg_bias_ue)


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
    # -- the loop's tip-force estimate (core/force.py) --
    #: strain noise rms its σ assumes, µε (measured at rest on the testbed: sim.fbg_noise_ue)
    force_noise_ue: float = 2.6
    #: 1σ of a tendon tension from the drives' torque feedback, N (a torque count is
    #: 0.066 N of tension on the shipped drives: 0.019 N rms of rounding)
    force_tension_sigma_N: float = 0.02
    #: how far the drives' tension feedback lags the FBG sample, s (the torque comes with the
    #: next SYNC's answer; 2 ticks at 100 Hz measured on the simulated drives): a changing
    #: tension is uncertain by its rate times this
    force_tension_lag_s: float = 0.02
    #: 1σ model error of the actuation moment and of the tendons' compression at a station
    #: (0 on the simulated testbed, whose friction the estimate's model is; on hardware set
    #: them from a free-motion run until its ±2σ covers 90–99 % of the samples)
    force_model_sigma_Nmm: float = 0.0
    force_model_sigma_N: float = 0.0
    #: the Kalman filter's random walk of the tip force, N/√s (larger: faster, noisier)
    force_filter_N_per_sqrt_s: float = 0.03
    #: a tip force this large (and significant at 3σ) is a contact, N
    force_contact_N: float = 0.02
    #: the tendons' compression at each station when the FBG references were tared (ε₀ := 0
    #: then), N; empty: never tared (λ₀ of an unstrained fibre). Set by a tare, stored with it
    force_axial_zero_N: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        for name in (
            "force_noise_ue",
            "force_tension_sigma_N",
            "force_filter_N_per_sqrt_s",
            "force_contact_N",
        ):
            positive(name, getattr(self, name))
        for i, v in enumerate(self.force_axial_zero_N):
            finite(f"force_axial_zero_N[{i}]", v)
        non_negative("force_tension_lag_s", self.force_tension_lag_s)
        non_negative("force_model_sigma_Nmm", self.force_model_sigma_Nmm)
        non_negative("force_model_sigma_N", self.force_model_sigma_N)
        kinds = ("segment", "linear", "cubic")
        if self.interpolation not in kinds:
            raise ParameterError(
                "interpolation", f"must be one of {', '.join(kinds)}, got {self.interpolation!r}"
            )
        positive("step_mm", self.step_mm)
        n = self.model_links_per_segment
        if isinstance(n, bool) or not isinstance(n, int) or n < 2:
            raise ParameterError("model_links_per_segment", f"must be an integer >= 2, got {n!r}")
        positive("moment_prior_Nmm", self.moment_prior_Nmm)
        positive("force_prior_N", self.force_prior_N)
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
        finite("min_mm", self.min_mm)
        finite("max_mm", self.max_mm)
        positive("max_speed_mm_per_s", self.max_speed_mm_per_s)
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
        positive("tolerance_rad", self.tolerance_rad)
        if self.max_iterations < 1:
            raise ParameterError("max_iterations", "must be >= 1")
