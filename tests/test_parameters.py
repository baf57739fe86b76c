"""The name <-> vector mapping of subject parameters (`fesloop.leg.parameters.ParameterSpace`):
every name is one number of the subject and one entry of the integrator's vectors, the three
ways of writing values (into a subject, into the vectors, back out) agree, and nothing outside
`fesloop.leg` indexes the parameter or state vector by a number."""

from __future__ import annotations

import ast
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fesloop.leg import EffectConfig, dump_subject, parse_subject, parameter_vector
from fesloop.leg.effects import EFFECTS, effect_arrays
from fesloop.leg.parameters import BASE_PARAMETERS, ParameterSpace, parameter_info

REPO = Path(__file__).resolve().parent.parent
EFFECT_PARAMETERS = tuple(f"effects.{name}.{p.name}" for name, spec in EFFECTS.items() for p in spec.parameters)


@pytest.fixture(scope="module")
def every_effect(default_subject):
    subject = default_subject
    for name in EFFECTS:
        subject = subject.with_effect(EffectConfig(name))
    return subject


def nearby_values(space, subject, seed=0):
    """The subject's values, each moved by a different few percent and a different tiny offset:
    all different (to see which lands where), and still a valid subject."""
    rng = np.random.default_rng(seed)
    return space.vector(subject) * (1.0 - 0.05 * rng.random(len(space))) + 1e-9 * np.arange(1, len(space) + 1)


def test_every_base_name_is_one_entry_of_the_integrators_vector(default_subject):
    space = ParameterSpace(BASE_PARAMETERS)
    values = nearby_values(space, default_subject)
    p, epar = space.packer(default_subject)(values)
    assert p.size == len(BASE_PARAMETERS) and epar.size == 0
    assert sorted(p) == sorted(values)                              # a permutation: each name once
    where = [int(np.flatnonzero(p == value)[0]) for value in values]   # each name's entry
    np.testing.assert_array_equal(parameter_vector(default_subject)[where], space.vector(default_subject))


def test_writing_into_a_subject_and_into_the_vectors_agree(every_effect):
    """with_vector (a new Subject) and packer (the fast path of a fit) give the same numbers."""
    space = ParameterSpace(BASE_PARAMETERS + EFFECT_PARAMETERS)
    values = nearby_values(space, every_effect, seed=1)
    written = space.with_vector(every_effect, values)
    p, epar = space.packer(every_effect)(values)
    np.testing.assert_array_equal(p, parameter_vector(written))
    np.testing.assert_array_equal(epar, effect_arrays(written).params)
    np.testing.assert_array_equal(space.vector(written), values)
    # the subject written is a valid subject file's, with the values in their keys
    again = parse_subject(tomllib.loads(dump_subject(written)))
    np.testing.assert_array_equal(space.vector(again), values)


def test_a_few_names_change_only_their_own_numbers(default_subject):
    space = ParameterSpace(["passive.knee.c2", "shank.inertia", "muscles.knee_extensor.b1"])
    moved = space.with_vector(default_subject, [3.25, 0.2, 0.375])
    assert moved.passive.knee.stiffness[1] == 3.25 and moved.shank.inertia == 0.2
    assert moved.muscles.knee_extensor.torque_velocity[0] == 0.375
    before, after = parameter_vector(default_subject), parameter_vector(moved)
    assert np.count_nonzero(before != after) == 3
    assert moved.thigh == default_subject.thigh and moved.passive.hip == default_subject.passive.hip
    assert space.units == ("1/rad", "kg m^2", "s/rad")
    assert space.keys == ("passive.knee.stiffness", "shank.inertia", "muscles.knee_extensor.torque_velocity")


def test_bounds_are_the_models_conventions_in_si():
    assert (parameter_info("passive.hip.c4").lower, parameter_info("passive.hip.c4").upper) == (-math.inf, 0.0)
    assert parameter_info("passive.knee.c1").lower == 0.0 and parameter_info("passive.knee.c5").lower == -math.inf
    assert parameter_info("muscles.hip_flexor.b2").lower == 1.0                  # g = 1 when isometric
    assert (parameter_info("muscles.hip_flexor.delay").unit, parameter_info("muscles.hip_flexor.delay").upper) == \
        ("s", 1.0)
    spec = EFFECTS["fatigue"].parameter("floor")
    info = parameter_info("effects.fatigue.floor")
    assert (info.lower, info.upper, info.unit) == (spec.lower, spec.upper, spec.unit)


def test_the_default_subject_lies_within_the_bounds(default_subject):
    space = ParameterSpace(BASE_PARAMETERS)
    values = space.vector(default_subject)
    assert np.all(values >= space.lower) and np.all(values <= space.upper)


@pytest.mark.parametrize("names, message", [
    (["passive.knee.c7"], r"unknown subject parameter 'passive\.knee\.c7'"),
    (["effects.fatigue.speed"], r"unknown subject parameter 'effects\.fatigue\.speed'"),
    (["shank.inertia", "shank.inertia"], r"parameter 'shank\.inertia' named twice"),
])
def test_a_wrong_name_is_refused(names, message):
    with pytest.raises(ValueError, match=message):
        ParameterSpace(names)


def test_an_effect_parameter_needs_the_effect_switched_on(default_subject):
    space = ParameterSpace(["effects.fatigue.floor"])
    with pytest.raises(ValueError, match=r"effect 'fatigue' is not switched on"):
        space.vector(default_subject.without_effects())


def _index_imports(path: Path) -> list[str]:
    """The indices of fesloop.leg.layout a module uses: into the parameter vector (P_*, SEG_*,
    PAS_*, MUS_*) or the state vector (X_*, STATE_BASE)."""
    def is_index(name):
        return name.split("_")[0] in ("P", "SEG", "PAS", "MUS", "X") or name == "STATE_BASE"

    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module == "fesloop.leg.layout":
            found += [alias.name for alias in node.names if is_index(alias.name)]
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "layout":
            found += [node.attr] if is_index(node.attr) else []
    return found


def test_no_module_outside_leg_indexes_the_parameter_or_state_vector_by_a_number():
    modules = [p for folder in ("analysis", "controllers", "nodes", "fesloop") for p in (REPO / folder).rglob("*.py")]
    assert modules
    offenders = {str(p.relative_to(REPO)): _index_imports(p) for p in modules if _index_imports(p)}
    assert offenders == {}
