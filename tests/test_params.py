import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from core.errors import ParameterError
from core.params import (
    Manipulator,
    Tendon,
    load_manipulator,
    manipulator_from_config,
    manipulator_from_dict,
    testbed,
)


def test_testbed_matches_table_1() -> None:
    m = testbed()
    assert m.length_mm == 160.0
    assert [s.length_mm for s in m.segments] == [80.0, 80.0]
    assert [t.offset_mm for t in m.segments[0].tendons] == [7.5, 7.5]
    assert [t.offset_mm for t in m.segments[1].tendons] == [6.0, 6.0]
    assert [t.stiffness_N_per_mm for s in m.segments for t in s.tendons] == [5.37, 4.15, 5.12, 3.92]
    assert all(s.guide_spacing_mm == 16.0 for s in m.segments)
    assert m.fbg.grating_count == 12
    # EI = E_p π/64 (1.8⁴ − 1.07⁴) + E_n π/64 · 1.0⁴
    ei = 3800 * math.pi / 64 * (1.8**4 - 1.07**4) + 75000 * math.pi / 64
    assert m.backbone_bending_stiffness_Nmm2 == pytest.approx(ei, rel=1e-12)
    assert m.default_links == 20


def test_toml_overrides_preset(tmp_path: Path) -> None:
    f = tmp_path / "lab.toml"
    f.write_text(
        'name = "lab"\n[rigid_link]\nlinks_per_segment = 15\n'
        "[fbg]\nstations_mm = [10.0, 50.0, 90.0, 130.0]\n"
    )
    m = load_manipulator(f)
    assert m.name == "lab"
    assert m.default_links == 30
    assert m.fbg.stations_mm == (10.0, 50.0, 90.0, 130.0)
    assert m.segments == testbed().segments


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"segments": [{"length_mm": -3.0, "tendons": []}]}, "segments[0].length_mm"),
        ({"segments": [{"length_mm": 0.0, "tendons": []}]}, "segments[0].length_mm"),
        (
            {
                "segments": [
                    {
                        "length_mm": 80.0,
                        "tendons": [{"offset_mm": "x", "angle_deg": 0, "stiffness_N_per_mm": 1}],
                    }
                ]
            },
            "segments[0].tendons[0].offset_mm",
        ),
        ({"fbg": {"stations_mm": [20.0, 10.0]}}, "fbg.stations_mm"),
        ({"fbg": {"stations_mm": [20.0, 200.0]}}, "fbg.stations_mm"),
        (
            {
                "backbone": [
                    {"outer_diameter_mm": 1.0, "inner_diameter_mm": 2.0, "youngs_modulus_MPa": 1.0}
                ]
            },
            "backbone[0].inner_diameter_mm",
        ),
        ({"rigid_link": {"links_per_segment": 0}}, "rigid_link.links_per_segment"),
        ({"colour": "red"}, "colour"),
        ({"insertion": {"min_mm": 10.0, "max_mm": 5.0}}, "insertion.max_mm"),
        ({"fbg": {"photoelastic_coefficient": float("nan")}}, "fbg.photoelastic_coefficient"),
        ({"fbg": {"temperature_compensation": "auto"}}, "fbg.temperature_compensation"),
        ({"fbg": {"temperature_compensation": "reference"}}, "fbg.temperature_compensation"),
        ({"fbg": {"reference_wavelengths_nm": [1550.0] * 11}}, "fbg.reference_wavelengths_nm"),
        ({"fbg": {"max_strain_ue": 0}}, "fbg.max_strain_ue"),
        ({"sensing": {"interpolation": "spline"}}, "sensing.interpolation"),
        ({"sensing": {"model_links_per_segment": 1}}, "sensing.model_links_per_segment"),
        ({"sensing": {"force_prior_N": -1.0}}, "sensing.force_prior_N"),
    ],
)
def test_bad_values_name_their_field(data: Any, field: Any) -> None:
    with pytest.raises(ParameterError) as e:
        manipulator_from_dict(data, testbed())
    assert e.value.field == field
    assert str(e.value).startswith(field + ":")


def test_bad_toml_is_reported(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("name = \n")
    with pytest.raises(ParameterError, match="invalid TOML"):
        load_manipulator(f)
    with pytest.raises(ParameterError, match="cannot read"):
        load_manipulator(tmp_path / "missing.toml")


def test_round_trip_through_dict() -> None:
    m = testbed()
    assert manipulator_from_dict(m.to_dict()) == m


def test_sensing_and_temperature_settings_load_from_toml(tmp_path: Path) -> None:
    f = tmp_path / "lab.toml"
    f.write_text(
        '[fbg]\ntemperature_reference_nm = 1585.0\ntemperature_compensation = "reference"\n'
        '[sensing]\ninterpolation = "cubic"\nmodel_planar = true\n'
    )
    m = load_manipulator(f)
    assert m.fbg.wavelength_count == 13
    assert m.sensing.interpolation == "cubic" and m.sensing.model_planar


def test_a_new_array_layout_drops_the_presets_reference_wavelengths() -> None:
    m = manipulator_from_dict({"fbg": {"stations_mm": [30.0, 90.0, 150.0]}}, testbed())
    assert m.fbg.reference_wavelengths_nm == ()  # to be tared, not silently mismatched
    assert m.fbg.strain_order[:4] == ("s1a", "s1b", "s1c", "s2a")


def test_the_loop_steers_planar_layouts_and_names_the_tendon_of_others() -> None:
    """``Manipulator.check_steerable``: the testbed passes; a segment of 4 tendons, a tendon
    out of the bending plane, a pair on one side are named (field and what would do)."""
    base = testbed()
    base.check_steerable()
    seg = base.segments[1]
    t0, t1 = seg.tendons

    def with_tendons(*tendons: Tendon) -> Manipulator:
        return replace(base, segments=(base.segments[0], replace(seg, tendons=tendons)))

    cases = [
        (
            (t0, replace(t0, angle_deg=90.0), t1, replace(t1, angle_deg=270.0)),
            "segments[1].tendons",
            "4 tendons",
        ),
        ((t0, replace(t1, angle_deg=90.0)), "segments[1].tendons[1].angle_deg", "90°"),
        ((t0, replace(t1, angle_deg=360.0)), "segments[1].tendons[1].angle_deg", "same side"),
    ]
    for tendons, field, said in cases:
        with pytest.raises(ParameterError) as e:
            with_tendons(*tendons).check_steerable()
        assert e.value.field == field and said in e.value.message, (field, str(e.value))
    with_tendons(replace(t0, angle_deg=180.0), replace(t1, angle_deg=0.0)).check_steerable()


def test_the_spatial_preset_is_the_testbed_with_four_tendons_per_segment() -> None:
    """``preset = "spatial"``: the testbed's segments, backbone and FBG array; four tendons per
    segment at 90° with the testbed's offsets and stiffnesses; not steered (yet)."""
    base, sp = testbed(), manipulator_from_config({"preset": "spatial"})
    assert sp.backbone == base.backbone and sp.fbg == base.fbg
    assert sp.insertion == base.insertion
    for seg, ref in zip(sp.segments, base.segments, strict=True):
        assert seg.length_mm == ref.length_mm
        assert [t.angle_deg for t in seg.tendons] == [0.0, 90.0, 180.0, 270.0]
        assert {t.offset_mm for t in seg.tendons} == {ref.tendons[0].offset_mm}
        k = [t.stiffness_N_per_mm for t in seg.tendons]
        assert (
            k == [ref.tendons[0].stiffness_N_per_mm] * 2 + [ref.tendons[1].stiffness_N_per_mm] * 2
        )
    with pytest.raises(ParameterError, match=r"segments\[0\]\.tendons"):
        sp.check_steerable()
    with pytest.raises(
        ParameterError, match="unknown preset 'helix' \\(known: testbed, spatial, none\\)"
    ):
        manipulator_from_config({"preset": "helix"})
