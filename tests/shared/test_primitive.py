import json

import jsonschema

import numpy as np
import pytest

from shared import rbf
from shared.primitive import Adverb, Exemplar, Primitive, PrimitiveFileError
from shared.schemas import all_models, schema_path, schema_text


def synthetic_primitive(k: int = 25) -> Primitive:
    """A two-adverb, 4-exemplar 'reach' over three shoulder/elbow DOFs, bell-shaped in time."""
    t = np.linspace(0.0, 1.0, 200)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5  # minimum-jerk profile
    exemplars = []
    for a in (0.0, 1.0):
        for b in (0.0, 1.0):
            angles = np.stack([(-1.2 - 0.3 * a) * s, (0.4 * b - 0.2) * s, -1.5 + (1.3 + 0.2 * a) * s], axis=1)
            exemplars.append(Exemplar(adverbs=[a, b], duration_s=0.5 + 0.1 * a,
                                      coefficients=rbf.fit_coefficients(t, angles, k).tolist(), source="synthetic"))
    return Primitive(name="reach", dofs=["r_shoulder_y", "r_shoulder_z", "r_elbow_y"], rbf_count=k,
                     adverbs=[Adverb(name="height", min=0, max=1, unit=""), Adverb(name="side", min=0, max=1, unit="")],
                     exemplars=exemplars)


@pytest.fixture
def prim() -> Primitive:
    return synthetic_primitive()


def test_round_trip_is_lossless(prim, tmp_path):
    path = prim.save(tmp_path / "reach.json")
    again = Primitive.load(path)
    assert again == prim
    assert again.content_hash == prim.content_hash
    np.testing.assert_array_equal(again.coefficient_array, prim.coefficient_array)


def test_variation_reproduces_exemplars(prim):
    t = np.linspace(0, 1, 30)
    for i, ex in enumerate(prim.exemplars):
        coeffs, duration = prim.variation(ex.adverbs)
        np.testing.assert_allclose(coeffs, prim.coefficient_array[i], atol=1e-10)
        assert duration == pytest.approx(ex.duration_s, abs=1e-10)
        np.testing.assert_allclose(prim.trajectory(ex.adverbs, t), prim.exemplar_trajectory(i, t), atol=1e-9)


def _mutated(prim: Primitive, edit) -> str:
    data = json.loads(prim.to_json())
    edit(data)
    return json.dumps(data)


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda d: d["exemplars"][1].__setitem__("duration_s", -1), "exemplars.1.duration_s"),
        (lambda d: d["exemplars"][2]["coefficients"][0].pop(), "exemplars.2.coefficients.0 (r_shoulder_y)"),
        (lambda d: d["exemplars"][0]["adverbs"].append(0.5), "exemplars.0.adverbs"),
        (lambda d: d["exemplars"][3]["adverbs"].__setitem__(0, 7.0), "exemplars.3.adverbs.0 (height=7.0)"),
        (lambda d: d.__setitem__("dofs", ["a", "a", "b"]), "listed twice"),
        (lambda d: d.__setitem__("name", "Bad Name"), "name"),
        (lambda d: d.__setitem__("colour", "red"), "colour"),
        (lambda d: d["adverbs"][0].__setitem__("max", -5), "adverbs.0"),
        (lambda d: d.__setitem__("exemplars", d["exemplars"][:1]), "exemplars"),
    ],
)
def test_validation_errors_name_the_field(prim, edit, field):
    with pytest.raises(PrimitiveFileError) as info:
        Primitive.from_json(_mutated(prim, edit), origin="reach.json")
    assert field in str(info.value) and str(info.value).startswith("reach.json: ")


def test_non_finite_and_non_json_are_rejected(prim, tmp_path):
    text = prim.to_json().replace('"duration_s": 0.5', '"duration_s": NaN', 1)
    with pytest.raises(PrimitiveFileError, match="duration_s"):
        Primitive.from_json(text)
    bad = tmp_path / "broken.json"
    bad.write_text('{"name": "x",')
    with pytest.raises(PrimitiveFileError, match=r"broken.json: not valid JSON: line 1"):
        Primitive.load(bad)
    with pytest.raises(PrimitiveFileError, match="cannot read"):
        Primitive.load(tmp_path / "missing.json")


def test_committed_schemas_match_the_models():
    for name, model in all_models().items():
        assert schema_path(name).read_text() == schema_text(model), f"regenerate: python -m shared.schemas ({name})"


def test_primitive_schema_accepts_a_file_and_rejects_a_broken_one(prim):
    schema = json.loads(schema_path("primitive").read_text())
    jsonschema.validate(json.loads(prim.to_json()), schema)
    broken = json.loads(prim.to_json())
    broken["exemplars"][0]["duration_s"] = "slow"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, schema)


def test_resolve_primitive_by_name_or_path(tmp_path):
    from shared.primitive import PRIMITIVES_DIR, resolve_primitive

    assert resolve_primitive("jab") == PRIMITIVES_DIR / "jab.json"
    path = synthetic_primitive().save(tmp_path / "reach.json")
    assert resolve_primitive(str(path)) == path
    with pytest.raises(PrimitiveFileError, match=r"no primitive 'kick' in .*known: .*jab"):
        resolve_primitive("kick")
    with pytest.raises(PrimitiveFileError, match="no such primitive file"):
        resolve_primitive(str(tmp_path / "missing.json"))


def _edited(prim: Primitive, edit) -> Primitive:
    return Primitive.from_json(_mutated(prim, edit))


def test_differences_compare_trajectories_not_coefficients(prim):
    """The weakest direction of the basis (what another CPU's BLAS moves) changes coefficients
    and the content hash but not the movement; a 2e-6 rad shift of one DOF (rows of the basis
    sum to 1) is a different movement."""
    assert prim.differences(prim) == []
    weakest = np.linalg.svd(rbf.basis_matrix(np.linspace(0, 1, 401), 25))[2][-1]

    def move(d):
        for ex in d["exemplars"]:
            ex["coefficients"] = (np.array(ex["coefficients"]) + 0.3 * weakest).tolist()

    moved = _edited(prim, move)
    assert np.abs(moved.coefficient_array - prim.coefficient_array).max() > 0.03
    assert moved.content_hash != prim.content_hash  # a cache key, not the identity of the movement
    assert prim.differences(moved) == []

    def shift(d):
        d["exemplars"][2]["coefficients"][1] = [c + 2e-6 for c in d["exemplars"][2]["coefficients"][1]]

    found = prim.differences(_edited(prim, shift))
    assert found[0].startswith("exemplars.2: joint angles differ by up to 2.00e-06 rad > 1e-06 (r_shoulder_z")
    assert any(f.startswith("interpolated at [") for f in found)  # the blend moves too
    assert prim.differences(_edited(prim, shift), tol_rad=3e-6) == []


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda d: d["exemplars"][1].__setitem__("duration_s", 0.501), "exemplars.1.duration_s: 0.5 != 0.501"),
        (lambda d: d["exemplars"][3]["adverbs"].__setitem__(1, 0.999999), "exemplars.3.adverbs: [1.0, 1.0] != [1.0, 0.999999]"),
        (lambda d: d["exemplars"][0].__setitem__("source", "elsewhere"), "exemplars.0.source: 'synthetic' != 'elsewhere'"),
        (lambda d: d["adverbs"][0].__setitem__("unit", "m"), "adverbs.0.unit: '' != 'm'"),
        (lambda d: d["precondition"].__setitem__("tolerance_rad", 0.05 + 2e-6), "precondition.tolerance_rad: 0.05"),
        (lambda d: d["precondition"]["joints"].__setitem__("r_elbow_y", -1.5), "precondition.joints: [] != ['r_elbow_y']"),
        (lambda d: d.__setitem__("dofs", ["r_shoulder_y", "r_shoulder_z", "r_elbow_z"]), "dofs: "),
    ],
)
def test_differences_compare_everything_else_exactly(prim, edit, expected):
    found = prim.differences(_edited(prim, edit))
    assert any(f.startswith(expected) for f in found), found


def test_differences_compare_precondition_angles_within_the_tolerance(prim):
    with_joint = _edited(prim, lambda d: d["precondition"]["joints"].__setitem__("r_elbow_y", -1.5))
    assert with_joint.differences(_edited(with_joint, lambda d: d["precondition"]["joints"].__setitem__("r_elbow_y", -1.5 + 5e-7))) == []
    found = with_joint.differences(_edited(with_joint, lambda d: d["precondition"]["joints"].__setitem__("r_elbow_y", -1.5 + 5e-6)))
    assert found == ["precondition.joints.r_elbow_y: -1.5 != -1.499995 (|Δ| = 5.00e-06 rad > 1e-06)"]


def test_probe_points_lie_inside_the_exemplar_span(prim):
    points = prim.probe_points()
    assert points.shape == (5, 2)  # the centre and the 2² quarter points
    assert np.allclose(points[0], [0.5, 0.5]) and {tuple(p) for p in points[1:]} == {(0.25, 0.25), (0.25, 0.75), (0.75, 0.25), (0.75, 0.75)}
