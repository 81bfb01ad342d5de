"""The systemd files: every unit passes `systemd-analyze verify`, the daemon's unit is rated at an
exposure of 2.0 or less by `systemd-analyze security`, and the CAN bring-up files use only keys
systemd-networkd knows. Skipped (with the reason) only where systemd-analyze is absent; CI
installs Debian's systemd package (scripts/test)."""

import configparser
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SYSTEMD = Path(__file__).resolve().parents[1] / "systemd"
NETWORKD = Path("/lib/systemd/systemd-networkd")
MAX_EXPOSURE = 2.0
UNIT_SUFFIXES = (".service", ".socket", ".target", ".timer", ".path", ".mount")

needs_analyze = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                   reason="systemd-analyze is not installed (Debian package systemd; "
                                          "scripts/test installs it on CI)")


def exec_start_venv(unit_text: str) -> str:
    """The virtual environment the unit runs boomd from (ExecStart=VENV/bin/boomd run …)."""
    m = re.search(r"^ExecStart=(/\S+)/bin/boomd run ", unit_text, re.M)
    assert m, "ExecStart= does not run VENV/bin/boomd run"
    return m.group(1)


def verify_unit(text: str, name: str = "boomd.service") -> None:
    """`systemd-analyze verify` on a unit's text: exit 0 and not one warning."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        path.write_text(text)
        proc = subprocess.run(["systemd-analyze", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and not (proc.stdout + proc.stderr).strip(), proc.stdout + proc.stderr


def unit_files():
    return sorted(p for p in SYSTEMD.iterdir() if p.suffix in UNIT_SUFFIXES)


def test_there_is_a_unit_to_check():
    assert [p.name for p in unit_files()] == ["boomd.service"]


@needs_analyze
@pytest.mark.parametrize("path", unit_files(), ids=lambda p: p.name)
def test_every_unit_file_passes_systemd_analyze_verify(path):
    """ExecStart's boomd is pointed at this test's own install (the one running the tests)."""
    text = path.read_text()
    boomd = Path(sys.executable).parent / "boomd"
    if not boomd.is_file():
        pytest.skip(f"no boomd script beside {sys.executable} to point ExecStart= at")
    if "ExecStart=" in text:
        text = text.replace(f"{exec_start_venv(text)}/bin/boomd", str(boomd))
    verify_unit(text, path.name)


@needs_analyze
def test_verify_would_catch_a_bad_key():
    """The check above is not vacuous: an unknown key is reported."""
    text = (SYSTEMD / "boomd.service").read_text().replace("[Service]\n", "[Service]\nProtectEverything=yes\n")
    text = text.replace(f"{exec_start_venv(text)}/bin/boomd", "/bin/true")
    with pytest.raises(AssertionError, match="ProtectEverything"):
        verify_unit(text)


def exposure(path: Path) -> tuple[float, str]:
    proc = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(path)], capture_output=True, text=True,
                          timeout=60)
    out = proc.stdout + proc.stderr
    m = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", out)
    assert m, out
    return float(m.group(1)), out


@needs_analyze
def test_the_daemon_unit_exposure_is_at_most_two():
    level, out = exposure(SYSTEMD / "boomd.service")
    assert level <= MAX_EXPOSURE, out


@needs_analyze
def test_the_exposure_figure_reacts_to_hardening(tmp_path):
    """Parsing is not vacuous: without the system-call filter and the address-family list the
    same unit is rated worse."""
    text = (SYSTEMD / "boomd.service").read_text()
    loose = re.sub(r"(?m)^(SystemCallFilter|RestrictAddressFamilies|IPAddressDeny|ProtectKernel\w*)=.*\n", "", text)
    (tmp_path / "boomd.service").write_text(loose)
    assert exposure(tmp_path / "boomd.service")[0] > exposure(SYSTEMD / "boomd.service")[0] + 0.5


def _unit(path: Path) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(strict=False, interpolation=None, delimiters=("=",))
    parser.optionxform = str
    parser.read(path)
    return parser


def test_the_daemon_waits_for_its_can_device_and_logs_to_its_logs_directory():
    unit = _unit(SYSTEMD / "boomd.service")
    device = "sys-subsystem-net-devices-can0.device"
    assert device in unit["Unit"]["BindsTo"] and device in unit["Unit"]["After"]
    assert device in unit["Install"]["WantedBy"]  # started again when the device comes back
    service = unit["Service"]
    assert service["LogsDirectory"] == "boomd" and service["UMask"] == "0077"
    assert set(service["RestrictAddressFamilies"].split()) == {"AF_CAN", "AF_UNIX", "AF_NETLINK"}
    assert service["MemoryDenyWriteExecute"] == "yes" and service["SystemCallArchitectures"] == "native"


def test_can_bring_up_500_kbit_with_restart_after_bus_off():
    net = _unit(SYSTEMD / "80-can0.network")
    assert net["Match"]["Name"] == "can0"
    assert net["CAN"]["BitRate"] == "500K" and net["CAN"]["RestartSec"]
    netdev = _unit(SYSTEMD / "80-vcan0.netdev")
    assert netdev["NetDev"]["Name"] == "vcan0" and netdev["NetDev"]["Kind"] == "vcan"
    assert _unit(SYSTEMD / "80-vcan0.network")["Match"]["Name"] == "vcan0"


@pytest.mark.skipif(not NETWORKD.is_file(), reason=f"{NETWORKD} is not installed (Debian package systemd)")
@pytest.mark.parametrize("name", ["80-can0.network", "80-vcan0.netdev", "80-vcan0.network"])
def test_networkd_knows_every_key(name):
    """systemd-networkd has no offline checker; its binary holds the table of the keys it parses
    (`Section.Key`), and a key it does not know would be ignored with a warning at boot."""
    table = NETWORKD.read_bytes()
    keys = [f"{section}.{key}" for section, body in _unit(SYSTEMD / name).items() if section != "DEFAULT"
            for key in body]
    assert keys
    unknown = [k for k in keys if k.encode() not in table]
    assert not unknown, unknown
