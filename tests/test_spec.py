"""Spec tier: a bad scenario is refused with the field and the reason; JSON round-trips."""

import json
import math

import pytest
from pydantic import ValidationError

import sphflow
from sphflow.engine.kernels import KERNELS
from sphflow.engine.rheology import LAWS
from sphflow.spec import MendesDutra, Numerics, Rheology, Scenario


def _base():
    return json.loads(sphflow.scenes.poiseuille(t_end=0.01).model_dump_json())


def _error_locs(spec):
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(spec)
    return [(".".join(str(p) for p in e["loc"]), e["msg"]) for e in info.value.errors()]


def test_json_round_trip_is_identical():
    s = sphflow.scenes.dam_break(dx=0.01)
    again = Scenario.model_validate_json(s.model_dump_json())
    assert again == s
    assert again.model_dump_json() == s.model_dump_json()


@pytest.mark.parametrize(
    "path,value,field,reason",
    [
        (("dx",), -1.0, "dx", "greater than 0"),
        (("numerics", "kernel"), "gaussian", "numerics.kernel", "unknown kernel"),
        (("numerics", "cfl"), 2.0, "numerics.cfl", "less than or equal to 0.5"),
        (("t_end",), 0.0, "t_end", "greater than 0"),
        (("material", "rho0"), "heavy", "material.rho0", "valid number"),
        (("material", "rheology", "model"), "bingo", "material.rheology", "does not match any of the expected tags"),
        (("numerics", "colour"), "red", "numerics.colour", "Extra inputs are not permitted"),
        (("output_fields",), ["density", "enstrophy"], "output_fields", "unknown output field"),
        (("numerics", "kernel_correction"), "pairs", "numerics.kernel_correction", "'gradient', 'quadratic' or 'full'"),
    ],
)
def test_bad_field_is_named(path, value, field, reason):
    spec = _base()
    node = spec
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    locs = _error_locs(spec)
    assert any(loc.startswith(field) and reason in msg for loc, msg in locs), locs


def test_kernel_correction_takes_the_old_booleans():
    """kernel_correction was a bool before 'gradient': stored scenarios still load."""
    for value, mode in ((True, "full"), (False, "off"), ("gradient", "gradient")):
        spec = _base()
        spec["numerics"]["kernel_correction"] = value
        assert Scenario.model_validate(spec).numerics.kernel_correction == mode


def test_quadratic_gradient_is_2d():
    """The quadratic fit is written for 2D: a 3D scene is refused, the field named."""
    spec = json.loads(sphflow.scenes.dam_break(dim=3, dx=0.2, t_end=0.01).model_dump_json())
    spec["numerics"]["kernel_correction"] = "quadratic"
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(spec)
    msg = str(info.value)
    assert "numerics.kernel_correction = 'quadratic'" in msg and "3D" in msg, msg
    spec["numerics"]["kernel_correction"] = "gradient"
    Scenario.model_validate(spec)


def test_vector_length_must_match_dimension():
    spec = _base()
    spec["gravity"] = [0.0, 0.0, -9.81]
    locs = _error_locs(spec)
    assert any("gravity has 3 components, dim is 2" in msg for _, msg in locs)


def test_block_outside_domain_is_refused():
    spec = _base()
    spec["fluid"][0]["hi"][1] = 1.0
    assert any("reaches outside the domain" in msg for _, msg in _error_locs(spec))


def test_periodic_axis_shorter_than_three_kernel_radii():
    spec = _base()
    spec["domain"]["hi"][0] = 0.0001
    spec["fluid"][0]["hi"][0] = 0.0001
    for w in spec["walls"]:
        w["hi"][0] = 0.0001
    assert any("at least 3 kernel radii" in msg for _, msg in _error_locs(spec))


@pytest.mark.parametrize(
    "rheology,reason",
    [
        ({"model": "mendes_dutra", "n": 0.5, "tau0": 1.0, "K": 1.0}, "missing: eta0"),
        ({"model": "mendes_dutra", "n": 0.5, "tau0": 1.0, "K": 1.0, "eta0": 5.0, "J": 3.0}, "either eta0 or J"),
        ({"model": "mendes_dutra", "n": 0.5, "J": 3.0}, "needs its scales"),
        ({"model": "mendes_dutra", "n": 0.5, "J": 3.0, "shear_rate_scale": 2.0}, "needs both"),
        ({"model": "mendes_dutra", "n": 0.0, "tau0": 1.0, "K": 1.0, "eta0": 5.0}, "greater than 0"),
        ({"model": "newtonian", "viscosity": -1.0}, "greater than or equal to 0"),
        ({"model": "bingham", "tau0": 1.0}, "Field required"),
        ({"model": "power_law", "K": 1.0, "n": 0.5, "eta_min": 10.0, "eta_max": 1.0}, "must be below eta_max"),
        ({"model": "cross", "eta0": 1.0, "eta_inf": 2.0, "time_constant": 1.0}, "must not exceed eta0"),
        ({"model": "cross", "eta0": 1.0, "time_constant": 1.0, "m": 1.5}, "less than or equal to 1"),
        ({"model": "carreau", "eta0": 1.0, "time_constant": 1.0, "n": -0.1}, "greater than or equal to 0"),
        ({"model": "herschel_bulkley", "tau0": 1.0, "K": 1.0, "n": 0.5, "m": 0.0}, "greater than 0"),
    ],
)
def test_rheology_forms_are_checked(rheology, reason):
    spec = _base()
    spec["material"]["rheology"] = rheology
    locs = _error_locs(spec)
    assert any(loc.startswith("material.rheology") and reason in msg for loc, msg in locs), locs


def test_mendes_dutra_forms_agree():
    tau0, k, n, eta0 = 2.0, 0.7, 0.5, 40.0
    dim_form = MendesDutra(tau0=tau0, K=k, n=n, eta0=eta0)
    j = dim_form.jump_number()
    gamma_s = (tau0 / k) ** (1 / n)
    assert math.isclose(j, eta0 / tau0 * gamma_s - 1, rel_tol=1e-14)
    by_moduli = MendesDutra(J=j, n=n, tau0=tau0, K=k)
    by_scales = MendesDutra(J=j, n=n, shear_rate_scale=gamma_s, viscosity_scale=tau0 / gamma_s)
    for form in (by_moduli, by_scales):
        assert all(math.isclose(a, b, rel_tol=1e-13) for a, b in zip(form.dimensional(), (tau0, k, n, eta0)))


def test_registries_match_the_spec():
    """Kernel names and rheology tags the spec accepts are exactly those the engine implements."""
    tags = {m.model_fields["model"].default for m in Rheology.__origin__.__args__}
    assert tags == set(LAWS)
    for name in KERNELS:
        Numerics(kernel=name)
    with pytest.raises(ValidationError):
        Numerics(kernel="poly6")


def test_scene_keyword_errors_name_the_parameter():
    with pytest.raises(ValidationError) as info:
        sphflow.scenes.poiseuille(dx="fine")
    assert info.value.errors()[0]["loc"] == ("dx",)
    with pytest.raises(TypeError, match="unexpected keyword argument 'colour'"):
        sphflow.scenes.dam_break(colour="red")
    # numerics keywords reach the spec
    s = sphflow.scenes.hydrostatic(kernel="sextic", cfl=0.05, h_over_dx=2.5)
    assert (s.numerics.kernel, s.numerics.cfl, s.numerics.h_over_dx) == ("sextic", 0.05, 2.5)


def test_python_callers_may_pass_tuples_and_numpy_numbers_but_not_strings():
    """The spec is strict about numbers (a string is refused, naming its field) but takes
    what Python code naturally passes: tuples for lists, NumPy arrays and scalars."""
    import numpy as np

    s = sphflow.scenes.poiseuille(columns=np.int64(12), dx=np.float64(2.5e-5))
    assert s.dx == 2.5e-5 and type(s.dx) is float
    d = sphflow.scenes.dam_break().model_dump()
    assert sphflow.Scenario.model_validate({**d, "gravity": (0.0, -9.81)}).gravity == [0.0, -9.81]
    assert sphflow.Scenario(**{**d, "gravity": np.array([0.0, -9.81])}).gravity == [0.0, -9.81]
    with pytest.raises(ValidationError, match=r"dx\n.*valid number"):
        sphflow.scenes.dam_break(dx="1e-3")
    with pytest.raises(ValidationError, match=r"t_end\n.*valid number"):
        sphflow.Scenario.model_validate({**d, "t_end": "1e-4"})
