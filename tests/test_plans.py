import copy
import subprocess
import sys

import numpy as np
import pytest
import yaml

from boomd.errors import ValidationError
from boomd.plans import (FACE_DISTANCE_MM, HOLE_KINDS, Face, default_plan_path, generate_default_plan, load_plan,
                         parse_plan, sample_holes)


@pytest.fixture
def raw():
    return yaml.safe_load(default_plan_path().read_text())


def boomd(*args):
    return subprocess.run([sys.executable, "-m", "boomd", *args], capture_output=True, text=True)


def test_default_plan_is_valid_and_as_generated(model):
    plan = load_plan(None, model)
    assert 50 <= len(plan) <= 65
    assert set(plan.kinds()) == set(HOLE_KINDS)
    generated = generate_default_plan()
    assert [h.id for h in plan.holes] == [h.id for h in generated.holes]
    for a, b in zip(plan.holes, generated.holes):
        np.testing.assert_allclose(a.collar_mm, b.collar_mm, atol=0.051)
        np.testing.assert_allclose(a.toe_mm, b.toe_mm, atol=0.051)


def test_default_plan_follows_the_face_rules():
    face = Face()
    for hole in generate_default_plan().holes:
        assert hole.collar_mm[0] == face.face_x_mm
        if hole.kind in ("stoping", "cut"):
            assert np.degrees(np.arccos(hole.direction[0])) <= 0.5
        if hole.kind == "lifter":
            assert hole.collar_mm[2] == pytest.approx(face.z(300.0))
            assert 5.5 <= np.degrees(np.arcsin(-hole.direction[2])) <= 7.5
    contour = [h for h in generate_default_plan().holes if h.kind == "contour"]
    gaps = [np.linalg.norm(a.collar_mm - b.collar_mm) for a, b in zip(contour, contour[1:])]
    assert max(gaps) <= 700.0


def test_plan_check_cli_accepts_default_plan():
    proc = boomd("plan", "check", str(default_plan_path()))
    assert proc.returncode == 0, proc.stderr
    assert "contour" in proc.stdout and "lifter" in proc.stdout


def _break(raw, how):
    holes = raw["holes"]
    if how == "duplicate":
        holes[5]["id"] = holes[4]["id"]
        return holes[4]["id"]
    if how == "nonfinite":
        holes[7]["collar_mm"][1] = float("nan")
        return holes[7]["id"]
    if how == "short":
        holes[9]["toe_mm"] = [holes[9]["collar_mm"][0] + 400.0, *holes[9]["collar_mm"][1:]]
        return holes[9]["id"]
    if how == "long":
        holes[10]["toe_mm"] = [holes[10]["collar_mm"][0] + 6500.0, *holes[10]["collar_mm"][1:]]
        return holes[10]["id"]
    if how == "unknown_key":
        holes[11]["diameter_mm"] = 45
        return holes[11]["id"]
    if how == "unreachable":
        holes[12]["collar_mm"] = [12000.0, 0.0, 0.0]
        holes[12]["toe_mm"] = [15000.0, 0.0, 0.0]
        return holes[12]["id"]
    if how == "backwards":
        c = holes[13]["collar_mm"]
        holes[13]["toe_mm"] = [c[0] - 3000.0, c[1], c[2]]
        return holes[13]["id"]
    raise AssertionError(how)


BREAKS = ["duplicate", "nonfinite", "short", "long", "unknown_key", "unreachable", "backwards"]


@pytest.mark.parametrize("how", BREAKS)
def test_broken_plan_is_refused_naming_the_hole(raw, model, how):
    hole_id = _break(raw, how)
    with pytest.raises(ValidationError) as info:
        parse_plan(raw, "plan.yaml", model)
    assert f"hole {hole_id}" in str(info.value)


@pytest.mark.parametrize("how", BREAKS)
def test_plan_check_cli_refuses_broken_plan(raw, tmp_path, how):
    hole_id = _break(raw, how)
    path = tmp_path / "broken.yaml"
    path.write_text(yaml.safe_dump(raw))
    proc = boomd("plan", "check", str(path))
    assert proc.returncode != 0
    assert f"hole {hole_id}" in proc.stderr
    assert str(path) in proc.stderr


def test_plan_structure_errors(raw, tmp_path):
    bad = copy.deepcopy(raw)
    bad["holes"] = []
    with pytest.raises(ValidationError, match="non-empty list"):
        parse_plan(bad, "p.yaml")
    bad = copy.deepcopy(raw)
    bad["owner"] = "x"
    with pytest.raises(ValidationError, match="p.yaml: owner: unknown key"):
        parse_plan(bad, "p.yaml")
    (tmp_path / "x.yaml").write_text("holes: [\n")
    with pytest.raises(ValidationError, match="not valid YAML"):
        load_plan(tmp_path / "x.yaml")


def test_sampler_follows_the_distribution():
    holes = sample_holes(np.random.default_rng(3), 600)
    kinds = {k: [h for h in holes if h.kind == k] for k in HOLE_KINDS}
    assert all(len(v) > 40 for v in kinds.values())
    faces = np.array([h.collar_mm[0] for h in holes])
    assert FACE_DISTANCE_MM[0] <= faces.min() and faces.max() <= FACE_DISTANCE_MM[1]
    assert faces.max() - faces.min() > 400  # the face distance varies per hole
    for h in kinds["stoping"] + kinds["cut"]:
        assert np.degrees(np.arccos(h.direction[0])) <= 0.5 + 1e-9
    for h in kinds["lifter"]:
        assert 5.5 - 1e-9 <= np.degrees(np.arcsin(-h.direction[2])) <= 7.5 + 1e-9
    for h in kinds["contour"]:
        outward = np.linalg.norm(h.toe_mm[1:] - h.collar_mm[1:])
        assert 100 - 1e-6 <= outward <= 190 + 1e-6


def test_sampled_plan_cli_is_checkable(tmp_path):
    out = tmp_path / "held-out.yaml"
    assert boomd("plan", "sample", "--seed", "99", "--holes", "30", "--out", str(out)).returncode == 0
    proc = boomd("plan", "check", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "30 holes" in proc.stdout
