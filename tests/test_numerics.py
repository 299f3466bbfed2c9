"""The numerics a run uses: resolved in one place (sphflow.numerics), recorded in the trajectory,
reproducible from the record; the automatic choice; the seed preset; removed options refused."""

from __future__ import annotations

import json

import numpy as np
import pydantic
import pytest

import sphflow
from sphflow import validation
from sphflow.numerics import IMPLICIT_CROSSOVER, resolve, stiffness
from sphflow.derived import derive
from sphflow.spec import REMOVED_FIELDS, REMOVED_VALUES

H = 0.1


def _md_slump(j: float, dx: float = H / 10, **kw):
    """The issue's Mendes-Dutra column (n = 0.5, tau0 = 98.1 Pa, K = 10 Pa s^0.5), 0.1 m high."""
    law = {"model": "mendes_dutra", "J": j, "n": 0.5, "tau0": 98.1, "K": 10.0}
    return sphflow.scenes.slump(column_height=H, dx=dx, rheology=law, **kw)


def test_auto_takes_the_implicit_step_only_for_a_stiff_shear_dependent_law():
    stiff = _md_slump(1e4)
    resolved, choice = resolve(stiff)
    assert stiffness(stiff, derive(stiff), "wcsph") > 2 * IMPLICIT_CROSSOVER  # 55 at H/dx 10
    assert (resolved.numerics.viscosity_solver, resolved.numerics.pressure_solver) == ("implicit", "wcsph")
    assert "auto" in choice.viscosity_reason
    # the implicit step's own defaults are made concrete with it (a shear-dependent law: backward Euler)
    num = resolved.numerics
    assert (num.implicit_time_scheme, num.implicit_theta, num.picard_iterations, num.implicit_wall_passes) == \
        ("theta", 1.0, 1, 1)
    # a mild column (the scene's Bingham tau0' = 0.1 at H/dx 10), water and a channel stay explicit
    for scene in (sphflow.scenes.slump(dx=H / 10), sphflow.scenes.dam_break(), sphflow.scenes.couette()):
        num = resolve(scene)[0].numerics
        assert (num.viscosity_solver, num.pressure_solver) == ("explicit", "wcsph"), scene.name
        assert num.implicit_theta is None and num.picard_iterations is None
    # a named method is kept, and nothing of the spec is left unresolved
    named = resolve(_md_slump(1e4, viscosity_solver="explicit"))[0].numerics
    assert named.viscosity_solver == "explicit"
    assert "auto" not in named.model_dump_json()
    assert named.sound_speed > 0 and named.threads >= 1


def test_the_run_records_its_resolved_numerics_and_rerunning_them_is_bit_for_bit(tmp_path):
    """The stiff slump with the implicit step (the auto choice), a few frames: the file's numerics,
    put back in the given spec, give the same trajectory to the last bit."""
    s = _md_slump(1e4, t_end=0.06, output_interval=0.02)
    first = sphflow.run(s, output=tmp_path / "a.nc")
    recorded = json.loads(first.attrs["numerics"])
    assert recorded["viscosity_solver"] == "implicit" and recorded["pressure"] == {"solver": "wcsph"}
    assert first.attrs["numerics_choice"].startswith("viscosity_solver = implicit (auto:")
    given = sphflow.Scenario.model_validate_json(first.attrs["scenario"])
    assert given.numerics.viscosity_solver == "auto"
    again = sphflow.Scenario.model_validate({**json.loads(given.model_dump_json()), "numerics": recorded})
    second = sphflow.run(again, output=tmp_path / "b.nc")
    assert second.attrs["numerics"] == first.attrs["numerics"]
    assert int(second.attrs["steps"]) == int(first.attrs["steps"])
    for name in ("x", "y", "vx", "vy", "pressure", "density"):
        np.testing.assert_array_equal(second[name].values, first[name].values, err_msg=name)


def test_seed_preset_is_the_seed_papers_configuration():
    """The seed's stepping (sextic kernel, div of the stress tensor, explicit viscosity, WCSPH)
    for every field left unset; a field the spec names wins. Its Poiseuille start-up (20 across,
    t = 1 s): 12.3 % L2 measured, the stress-tensor scheme's undamped 2 dx mode (docs/numerics.md;
    the defaults give 2.2e-6): held within 15 %."""
    s = sphflow.scenes.poiseuille(width=1e-3, dx=5e-5, body_force=1e-4, t_end=1.0, preset="seed")
    num = resolve(s)[0].numerics
    assert (num.kernel, num.viscous_scheme, num.viscosity_solver, num.pressure_solver) == \
        ("sextic", "stress_tensor", "explicit", "wcsph")
    assert sphflow.Scenario.model_validate(
        {**json.loads(s.model_dump_json()), "numerics": {"preset": "seed", "kernel": "wendland_c2"}}
    ).numerics.kernel == "wendland_c2"
    ds = sphflow.run(s)
    assert validation.poiseuille_error(ds, 1e-3, 1e-4, 1e-6) < 0.15


@pytest.mark.parametrize("name", sorted(REMOVED_FIELDS))
def test_a_removed_field_is_refused_naming_it_and_its_replacement(name):
    kept, replaced_by = REMOVED_FIELDS[name]
    spec = json.loads(sphflow.scenes.dam_break().model_dump_json())
    spec["numerics"][name] = "something else" if kept is None or isinstance(kept, str) else 0.5
    with pytest.raises(pydantic.ValidationError) as err:
        sphflow.Scenario.model_validate(spec)
    (e,) = err.value.errors()
    assert e["loc"][0] == "numerics" and e["ctx"]["error"].loc == (name,)
    assert f"numerics.{name} was removed" in e["msg"] and replaced_by in e["msg"]
    if kept is not None:
        # an old spec naming what every run now does loads unchanged
        spec["numerics"][name] = kept
        assert name not in sphflow.Scenario.model_validate(spec).numerics.model_dump()


@pytest.mark.parametrize("field, value", sorted(REMOVED_VALUES))
def test_a_removed_solver_is_refused_with_its_replacement(field, value):
    spec = json.loads(sphflow.scenes.dam_break().model_dump_json())
    spec["numerics"][field] = value
    with pytest.raises(pydantic.ValidationError) as err:
        sphflow.Scenario.model_validate(spec)
    assert "take 'isph' or 'auto'" in err.value.errors()[0]["msg"]


def test_every_numerics_description_is_one_short_line():
    for model in (sphflow.spec.Numerics, *sphflow.spec.PRESSURE_METHODS.values()):
        for name, field in model.model_fields.items():
            if name == "solver":
                continue  # the union's tag
            text = field.description or ""
            assert 0 < len(text) <= 200 and "\n" not in text, (model.__name__, name)


def test_pressure_settings_are_a_union_per_solver():
    """A setting the chosen solver does not take cannot be set (named, with the solvers that take
    it); the flat keys of earlier specs fold into the union; the record holds the chosen solver's."""
    base = json.loads(sphflow.scenes.dam_break().model_dump_json())
    assert base["numerics"]["pressure"] == {"solver": "auto"}
    for numerics, loc, text in (
        ({"pressure": {"solver": "wcsph", "courant": 0.2}}, ("pressure", "courant"), "applies to pressure solver "
         "'isph' / 'implicit_wcsph', not to 'wcsph'"),
        ({"courant": 0.2}, ("pressure", "courant"), "not to 'auto'"),
        ({"pressure": {"solver": "implicit_wcsph", "tolerance": 1e-4}}, ("pressure", "tolerance"), "'isph', not to"),
        ({"pressure": {"solver": "isph", "relaxation": 0.5}}, ("pressure", "relaxation"), "not a setting of any"),
    ):
        with pytest.raises(pydantic.ValidationError) as err:
            sphflow.Scenario.model_validate({**base, "numerics": numerics})
        (e,) = err.value.errors()
        assert e["ctx"]["error"].loc == loc and text in e["msg"], e["msg"]
    flat = sphflow.scenes.dam_break(pressure_solver="isph", courant=0.15, pressure_tolerance=1e-4)
    nested = sphflow.Scenario.model_validate(
        {**base, "numerics": {"pressure": {"solver": "isph", "courant": 0.15, "tolerance": 1e-4}}})
    assert flat.numerics.pressure == nested.numerics.pressure and flat.numerics.pressure_solver == "isph"
    assert resolve(flat)[0].numerics.pressure == flat.numerics.pressure
    assert resolve(sphflow.scenes.dam_break())[0].numerics.pressure.model_dump() == {"solver": "wcsph"}
