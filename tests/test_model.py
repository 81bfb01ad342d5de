import copy

import pytest
import yaml

from boomd.errors import ValidationError
from boomd.model import default_model_path, load_model, parse_model


@pytest.fixture
def raw():
    return yaml.safe_load(default_model_path().read_text())


def test_packaged_model_loads(model):
    assert model.n_joints == 8
    assert list(model.prismatic) == [False, False, True, False, False, False, False, True]
    assert model.a_max[5] == pytest.approx(0.12)
    assert len(model.fingerprint) == 16


def test_fingerprint_is_of_content_not_formatting(raw, tmp_path):
    reformatted = tmp_path / "boom.yaml"
    reformatted.write_text(yaml.safe_dump(raw, default_flow_style=False))
    assert load_model(reformatted).fingerprint == load_model().fingerprint
    changed = copy.deepcopy(raw)
    changed["joints"][2]["a_max"] = 25.0
    assert parse_model(changed).fingerprint != load_model().fingerprint


@pytest.mark.parametrize("mutate, where, what", [
    (lambda d: d["joints"][3].update(colour="red"), "joints[3].colour", "unknown key"),
    (lambda d: d["joints"][1].pop("a_max"), "joints[1].a_max", "missing key"),
    (lambda d: d["joints"][0].update(range=[40, -40]), "joints[0].range", "below upper bound"),
    (lambda d: d["joints"][6].update(range=[-200, 180]), "joints[6].range", "within -180"),
    (lambda d: d["joints"][2].update(range=[-5, 1200]), "joints[2].range", "below 0 mm"),
    (lambda d: d["joints"][4].update(a_max=0), "joints[4].a_max", "positive"),
    (lambda d: d["joints"][4].update(type="spherical"), "joints[4].type", "not one of"),
    (lambda d: d["joints"][5].update(a_mm="wide"), "joints[5].a_mm", "expected a number"),
    (lambda d: d.update(extra=1), "boom.yaml: extra", "unknown key"),
    (lambda d: d["joints"].pop(), "joints", "8 joints"),
])
def test_bad_model_is_refused_with_key_path(raw, mutate, where, what):
    mutate(raw)
    with pytest.raises(ValidationError) as info:
        parse_model(raw, "boom.yaml")
    assert where in str(info.value)
    assert what in str(info.value)
