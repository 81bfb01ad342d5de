"""Config versions: a config of an older layout of keys (the packaged file of version 1, before the
actuator/output sections) is refused with one message naming what changed, not a list of missing keys."""

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from boomd.config import CONFIG_CHANGES, CONFIG_VERSION, _packaged, load_config, parse_config
from boomd.errors import ValidationError

V1 = Path(__file__).resolve().parent / "configs" / "boomd-v1.yaml"


def get(data, dotted):
    for part in dotted.split("."):
        data = data[part]
    return data


def test_the_packaged_config_is_the_current_version():
    assert _packaged()["version"] == CONFIG_VERSION
    assert sorted(CONFIG_CHANGES) == list(range(2, CONFIG_VERSION + 1))


def test_the_old_packaged_config_gets_one_message_naming_every_change():
    with pytest.raises(ValidationError) as err:
        load_config(V1)
    text = str(err.value)
    assert "version 1" in text and f"reads version {CONFIG_VERSION}" in text and "missing key" not in text
    for old, news in CONFIG_CHANGES[2]["renamed"]:
        assert old in text
        for new in news:
            value = get(_packaged(), new)
            assert f"{new} (packaged {value:g})" in text
    for key in CONFIG_CHANGES[2]["added"]:
        assert f"{key} (packaged " in text
    assert "keep_mb (packaged 20000)" in text and "time_limit_s (packaged 60)" in text


def test_the_command_line_prints_one_line_and_exits_2():
    out = subprocess.run([sys.executable, "-m", "boomd", "config", "check", str(V1)], capture_output=True, text=True)
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1 and "actuator.lag_s" in out.stderr


def test_the_table_of_changes_upgrades_the_old_file():
    """Applying CONFIG_CHANGES to the version-1 file (renamed and added keys given their packaged
    values) gives a valid config: the table names every change. Fails when someone adds a required
    key without an entry here."""
    data = yaml.safe_load(V1.read_text())
    for version in range(2, CONFIG_VERSION + 1):
        change = CONFIG_CHANGES[version]
        for old, news in change.get("renamed", ()):
            section, key = old.split(".")
            del data[section][key]
            for new in news:
                nsection, nkey = new.split(".")
                data.setdefault(nsection, {})[nkey] = copy.deepcopy(get(_packaged(), new))
        for key in change.get("added", ()):
            if "." in key:
                section, sub = key.split(".")
                data.setdefault(section, {})[sub] = copy.deepcopy(get(_packaged(), key))
            else:
                data[key] = copy.deepcopy(_packaged()[key])
    assert data["version"] == CONFIG_VERSION
    parse_config(data, "upgraded.yaml")


@pytest.mark.parametrize("version, what", [
    (CONFIG_VERSION + 1, "newer than this boomd reads"),
    ("2", "expected a whole number"),
    (True, "expected a whole number"),
])
def test_a_version_this_boomd_does_not_read_is_refused(version, what):
    data = copy.deepcopy(_packaged())
    data["version"] = version
    with pytest.raises(ValidationError) as err:
        parse_config(data, "rig.yaml")
    assert "rig.yaml: version" in str(err.value) and what in str(err.value)


def test_a_current_config_without_its_version_is_read_as_version_1():
    data = copy.deepcopy(_packaged())
    del data["version"]
    with pytest.raises(ValidationError, match="no `version:` key"):
        parse_config(data, "rig.yaml")


def test_a_log_of_the_last_version_replays_with_what_its_daemon_did():
    """A version-2 daemon's config (no `limits.slew`: it slewed per joint) as its log holds it is
    upgraded for replay with the behaviour it had; a version-1 config (renamed keys) is not."""
    from boomd.config import upgrade_logged

    old = copy.deepcopy(_packaged())
    old["version"] = 2
    del old["limits"]["slew"]
    with pytest.raises(ValidationError, match="version 2"):
        parse_config(old, "logged.yaml")
    config = parse_config(upgrade_logged(old), "logged.yaml")
    assert config.limits["slew"] == CONFIG_CHANGES[3]["implied"]["limits.slew"] == "per_joint"
    assert "slew" not in old["limits"]  # the logged data itself is left as it is
    v1 = yaml.safe_load(V1.read_text())
    assert upgrade_logged(v1) is v1


def test_every_implied_value_is_one_the_current_boomd_reads():
    for version in range(2, CONFIG_VERSION + 1):
        implied = CONFIG_CHANGES[version].get("implied", {})
        assert set(implied) <= set(CONFIG_CHANGES[version].get("added", ()))
        data = copy.deepcopy(_packaged())
        for dotted, value in implied.items():
            section, key = dotted.split(".")
            data[section][key] = value
        parse_config(data, "implied.yaml")
