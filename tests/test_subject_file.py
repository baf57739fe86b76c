"""Subject files: the shipped default matches Winter's table; write-then-read is lossless."""

import dataclasses

import pytest

from fesloop.leg import EffectConfig, dump_subject, load_subject, parse_subject, save_subject
from fesloop.leg.subject_file import update_subject_text
import tomllib


def test_default_subject_is_winters_75kg_175cm_adult(default_subject):
    mass, height = 75.0, 1.75
    thigh, shank = default_subject.thigh, default_subject.shank
    assert thigh.mass == pytest.approx(0.100 * mass, rel=1e-3)
    assert thigh.length == pytest.approx(0.245 * height, rel=2e-3)
    assert thigh.com == pytest.approx(0.433 * thigh.length, rel=3e-3)
    assert thigh.inertia == pytest.approx(thigh.mass * (0.323 * thigh.length) ** 2, rel=5e-3)
    assert shank.mass == pytest.approx(0.061 * mass, rel=1e-3)
    assert shank.length == pytest.approx(0.246 * height, rel=2e-3)
    assert shank.com == pytest.approx(0.606 * shank.length, rel=3e-3)
    assert shank.inertia == pytest.approx(shank.mass * (0.416 * shank.length) ** 2, rel=5e-3)


def test_write_then_read_is_lossless(default_subject, tmp_path):
    subject = dataclasses.replace(default_subject, name="odd", gravity=9.80665)
    subject = subject.with_effect(EffectConfig("joint_friction", (("hip_torque", 0.123456789012345),
                                                                   ("knee_torque", 1e-7),
                                                                   ("smoothing_velocity", 0.05))))
    path = save_subject(subject, tmp_path / "odd.toml")
    assert load_subject(path) == subject
    assert parse_subject(tomllib.loads(dump_subject(default_subject))) == default_subject


def test_updating_a_subject_file_keeps_its_comments_and_layout(default_subject, repo):
    """What `fit --out` writes: the starting file with only the fitted values changed."""
    text = (repo / "subjects" / "default.toml").read_text(encoding="utf-8")
    knee = dataclasses.replace(default_subject.passive.knee, stiffness=(0.07, 2.4, 1.1, -14.5, 0.01, 0.002),
                               viscosity=0.41)
    fitted = dataclasses.replace(default_subject, passive=dataclasses.replace(default_subject.passive, knee=knee))
    updated = update_subject_text(text, fitted)
    data = tomllib.loads(updated)
    assert data["passive"]["knee"]["stiffness"] == [0.07, 2.4, 1.1, -14.5, 0.01, 0.002]
    assert parse_subject(data) == fitted
    # the comment before the table and the one after the changed value survive; untouched lines are as they were
    assert "# Steep at extension (c4 = -15: the knee locks near 0) and soft in flexion.\n" in updated
    assert "viscosity = 0.41 " in updated and "# K, N m s/rad (knee pendulum tests: 0.1-0.6)" in updated
    changed = [line for line in updated.splitlines() if line not in text.splitlines()]
    assert [line.split("=")[0].strip() for line in changed] == ["stiffness", "viscosity"]
    assert "length = 0.430                 # 0.246 H" in updated      # a value's spelling is kept


def test_the_written_file_follows_the_declared_schema(default_subject):
    """`dump_subject` writes what `SubjectTable` declares: its keys in their order, each with its
    unit and doc as a comment, the effects in the subject's order; tomllib reads it back."""
    import tomlkit
    from msgspec import inspect as mi

    from fesloop.leg.subject_file import MuscleTable, SegmentTable, SubjectTable

    subject = default_subject.with_effect(EffectConfig("stretch_reflex", (("threshold", 0.4), ("gain", 1.5),
                                                                          ("delay", 0.05))))
    subject = subject.with_effect(EffectConfig("joint_friction", (("hip_torque", 0.2), ("knee_torque", 0.1),
                                                                  ("smoothing_velocity", 0.05))))
    text = dump_subject(subject)
    assert parse_subject(tomllib.loads(text)) == subject
    document = tomlkit.parse(text)
    # every declared table, in order ([uncertainty] only when the subject has standard errors,
    # [[terms]] only when it has free terms: tests/test_free_terms.py)
    assert list(document) == [field.name for field in mi.type_info(SubjectTable).fields
                              if field.name not in ("uncertainty", "terms")]
    assert list(document["effects"]) == ["stretch_reflex", "joint_friction"]  # not the registry's order
    for table, kind in ((document["shank"], SegmentTable), (document["muscles"]["knee_extensor"], MuscleTable)):
        assert list(table) == [field.name for field in mi.type_info(kind).fields]
    assert document["shank"]["mass"].trivia.comment == "# kg"
    assert document["shank"]["length"].trivia.comment == "# m, joint to joint"
    assert "a0 N m" in document["muscles"]["knee_extensor"]["torque_angle"].trivia.comment
    assert "Eq. 5" in text.split("[thigh]")[1].splitlines()[0]  # the table's own doc on its header


def test_the_uncertainty_table_reads_back_and_survives_an_update(default_subject, repo, tmp_path):
    """[uncertainty]: standard errors by parameter name, written by dump_subject and by
    update_subject_text (what `fit --out` writes), read back by tomllib as written."""
    subject = default_subject.with_uncertainty({"passive.knee.viscosity": 0.04, "muscles.knee_extensor.a0": 2.5})
    path = save_subject(subject, tmp_path / "known.toml")
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    assert data["uncertainty"] == {"passive.knee.viscosity": 0.04, "muscles.knee_extensor.a0": 2.5}
    assert load_subject(path) == subject and subject.standard_error("passive.knee.viscosity") == 0.04
    text = (repo / "subjects" / "default.toml").read_text(encoding="utf-8")
    updated = update_subject_text(text, subject)
    assert tomllib.loads(updated)["uncertainty"] == data["uncertainty"]
    # a refit that did not determine a value drops its old error
    fewer = subject.with_uncertainty({"passive.knee.viscosity": None})
    assert tomllib.loads(update_subject_text(updated, fewer))["uncertainty"] == {"muscles.knee_extensor.a0": 2.5}


@pytest.mark.parametrize("line, expected", [
    ('"passive.knee.visc" = 0.1', 'uncertainty.passive.knee.visc: expected a base parameter\'s name'),
    ('"passive.knee.viscosity" = -0.1', "uncertainty.passive.knee.viscosity: expected a standard error > 0 (N m s/rad)"),
    ('"passive.knee.viscosity" = "small"', "uncertainty.passive.knee.viscosity: expected a standard error > 0"),
])
def test_a_bad_uncertainty_is_one_line_naming_the_key(repo, tmp_path, line, expected):
    from fesloop.errors import UserError

    path = tmp_path / "bad.toml"
    path.write_text((repo / "subjects" / "default.toml").read_text(encoding="utf-8") + f"\n[uncertainty]\n{line}\n",
                    encoding="utf-8")
    with pytest.raises(UserError) as error:
        load_subject(path)
    assert str(error.value).startswith(f"{path}: {expected}") and "\n" not in str(error.value)
