"""Tasks on the liquid scenes: inference priors (no simulation) and baselines on growing point sets."""

from __future__ import annotations

import numpy as np
import pytest

from physgaia_env.scenes import load_scene
from physgaia_env.tasks.inference import NOT_INFERABLE, SCENE_PRIORS, SPLITS, ParameterPrior, episode_spec, scene_prior
from physgaia_env.tasks.metrics import PARAMETER_KINDS, parameter_error

LIQUID_SCENES = ("Ship", "Cereal", "Hanok", "Ice")
INFERRED = {"Ship": {("ship", "density_kg_m3")}, "Cereal": {("cereal", "density_kg_m3")},
            "Hanok": {("snow", "kinematic_viscosity_m2_s")}}


# ------------------------------------------------------------------------------------ priors
@pytest.mark.parametrize("scene", sorted(INFERRED))
def test_liquid_priors_hold_the_paper_values_and_the_env_accepts_every_draw(scene):
    base = load_scene(scene)
    paper = base.parameters()
    priors = scene_prior(scene)
    assert {(p.material, p.parameter) for p in priors} == INFERRED[scene]
    for prior in priors:
        spec = base.materials[prior.material].SPECS[prior.parameter]
        assert prior.low < paper[prior.material][prior.parameter] < prior.high, prior.key
        assert spec.low <= prior.ood_low and prior.ood_high <= spec.high, prior.key
    for split in SPLITS:
        for index in range(5):
            base.with_parameters(episode_spec(scene, split, index).params)  # raises ParameterError if refused


def test_the_liquid_density_and_an_inviscid_viscosity_are_never_inferred():
    """Density changes a liquid's motion only through the bodies in it; a viscosity of 0 has no log error."""
    for scene in INFERRED:
        base = load_scene(scene)
        for prior in scene_prior(scene):
            assert base.materials[prior.material].kind != "liquid" or prior.parameter != "density_kg_m3"
            assert base.parameters()[prior.material][prior.parameter] > 0


def test_ice_declares_no_prior_and_says_why():
    assert "Ice" in NOT_INFERABLE and "Ice" not in SCENE_PRIORS
    with pytest.raises(ValueError, match="scene 'Ice' has no parameter-inference task: its only material is inviscid water"):
        episode_spec("Ice", "test", 0)
    assert set(LIQUID_SCENES) <= set(SCENE_PRIORS) | set(NOT_INFERABLE)


def test_priors_over_unknown_parameters_or_with_the_wrong_scale_are_refused():
    with pytest.raises(ValueError, match=r"water.viscosity: unknown parameter 'viscosity'.*add a new one to metrics.PARAMETER_KINDS"):
        ParameterPrior("water", "viscosity", 1.0, 10.0, "log", 0.5, 20.0)
    with pytest.raises(ValueError, match=r"a linear prior needs a absolute error.*scored by log10_relative: use scale 'log'"):
        ParameterPrior("snow", "kinematic_viscosity_m2_s", 1.0, 10.0, "linear", 0.5, 20.0)


def test_kinematic_viscosity_is_scored_by_its_log10_relative_error():
    assert PARAMETER_KINDS["kinematic_viscosity_m2_s"] == "log10_relative"
    errors = parameter_error({"snow": {"kinematic_viscosity_m2_s": 100.0}}, {"snow": {"kinematic_viscosity_m2_s": 10.0}})
    assert errors["overall"] == {"log10_relative": pytest.approx(1.0), "absolute": None}
    with pytest.raises(ValueError, match="true kinematic_viscosity_m2_s of 'water' must be > 0"):
        parameter_error({"water": {"kinematic_viscosity_m2_s": 1e-3}}, {"water": {"kinematic_viscosity_m2_s": 0.0}})
