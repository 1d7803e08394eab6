"""PegConfig: SI defaults, and bad values refused with the offending field named."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from koopcli.systems.base import SimulationConfig
from koopcli.systems.peg import Peg, PegConfig


def test_defaults_validate_and_match_the_study():
    cfg = PegConfig()
    assert isinstance(cfg, SimulationConfig)
    assert (cfg.n_train, cfg.n_val, cfg.duration, cfg.dt) == (300, 60, 0.4, 1e-4)
    assert cfg.n_steps == 4001
    assert cfg.integrator == "fast"
    assert Peg.Config is PegConfig
    # Every field documents itself.
    for name, field in PegConfig.model_fields.items():
        assert field.description, name


def test_config_is_frozen_and_forbids_unknown_keys():
    cfg = PegConfig()
    with pytest.raises(ValidationError):
        cfg.stiffness = 2e6  # type: ignore[misc]
    with pytest.raises(ValidationError, match="stifness"):
        PegConfig(stifness=2e6)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("stiffness", -1e6),
        ("stiffness", 0.0),
        ("damping", -1.0),
        ("clearance", 0.0),
        ("clearance", -1e-3),
        ("chamfer_angle_deg", 0.0),
        ("chamfer_angle_deg", 90.0),
        ("chamfer_angle_deg", 120.0),
        ("peg_width", -0.02),
        ("peg_mass", 0.0),
        ("friction_coefficient", -0.1),
        ("friction_velocity", 0.0),
        ("gravity", -9.81),
        ("radius_c", 0.0),
        ("radius_a", -1e-4),
        ("side_fade", 0.0),
        ("side_fade", -2e-4),
        ("tilt_max_deg", -1.0),
        ("drop_height", (0.02, 0.002)),
        ("drop_height", (0.0, 0.01)),
        ("landing_fraction", (0.5, 1.5)),
        ("xdot_range", (0.1, -0.1)),
        ("contact_model", "hertz"),
        ("integrator", "euler"),
    ],
)
def test_bad_values_are_refused_with_the_field_named(field, value):
    with pytest.raises(ValidationError) as err:
        PegConfig(**{field: value})
    locs = {loc[0] for e in err.value.errors() for loc in [e["loc"]] if loc}
    assert field in locs


def test_too_coarse_dt_is_refused_with_what_to_lower():
    period = 2 * math.pi * math.sqrt(0.1 / 1e6)
    with pytest.raises(ValidationError, match="lower dt") as err:
        PegConfig(dt=period / 4)
    assert "stiffness" in str(err.value)
    # Softer contact makes the same dt acceptable.
    PegConfig(dt=period / 4, stiffness=1e6 / 4)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"chamfer_width": 5e-4}, "radius_a"),
        ({"hole_depth": 6e-3}, "hole_depth"),
        ({"side_fade": 6e-3, "peg_width": 0.02}, "side_fade"),
        ({"side_fade": 3e-3, "peg_width": 0.05, "peg_length": 0.01}, "side_fade"),
    ],
)
def test_inconsistent_geometry_is_refused(kwargs, name):
    with pytest.raises(ValidationError, match=name):
        PegConfig(**kwargs)


def test_sharp_a_and_the_fade_length_reach_the_geometry():
    cfg = PegConfig(radius_a=0.0, side_fade=1e-4)
    geo = Peg(cfg).geometry
    assert geo.radius_a == 0.0 and geo.side_fade == 1e-4
    assert PegConfig().side_fade == 2e-4  # ~sqrt(2 r_C d): where a rigid C meets the corner
    # A large rounding is no longer refused for the fade's sake: only the fade needs room.
    PegConfig(radius_c=6e-3)
