"""The runtime-only install (scripts/install-runtime): boomd in a fresh virtual environment from
`pip install` of a clean clone (no extras, not editable) runs its packaged default config, the
shipped policy included, without torch, MuJoCo, gymnasium, matplotlib or foxglove ever being imported, and
under the unit's MemoryDenyWriteExecute (PR_SET_MDWE, the kernel's form of it).

The clone is of the committed checkout (HEAD): what CI and a rig get, without the work tree's
untracked or uncommitted files."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
# Import names; the live view's foxglove-sdk (the `live` extra) is imported as foxglove.
HEAVY = ("torch", "mujoco", "gymnasium", "matplotlib", "foxglove")

# Runs `boomd run` in the installed environment and reports what it imported. PR_SET_MDWE (65)
# with PR_MDWE_REFUSE_EXEC_GAIN (1): no memory may become writable and executable, as under the
# unit's MemoryDenyWriteExecute=yes.
WRAPPER = """
import ctypes, json, sys
mdwe = ctypes.CDLL(None, use_errno=True).prctl(65, 1, 0, 0, 0) == 0
from boomd.cli import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "mdwe": mdwe, "modules": sorted(sys.modules)}))
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("needs git and a git checkout to clone")
    tmp = tmp_path_factory.mktemp("runtime")
    src, root = tmp / "src", tmp / "root"
    subprocess.run(["git", "clone", "--quiet", str(REPO), str(src)], check=True, timeout=120)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PYTHON"] = sys.executable
    proc = subprocess.run([str(src / "scripts" / "install-runtime"), "--prefix", str(root)], env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return src, root, proc


def test_the_runtime_install_runs_the_default_config_without_heavy_modules(installed, tmp_path):
    src, root, _ = installed
    venv_python = root / "opt" / "boomd" / "bin" / "python"
    # a regular install inside the venv, not a link to the clone
    where = subprocess.run([str(venv_python), "-I", "-c", "import boomd, sys; print(boomd.__file__)"],
                           capture_output=True, text=True, check=True, cwd=tmp_path).stdout.strip()
    assert where.startswith(str(root / "opt" / "boomd")), where
    listed = subprocess.run([str(venv_python), "-m", "pip", "list", "--format=json"], capture_output=True, text=True,
                            check=True).stdout
    names = {p["name"].lower() for p in json.loads(listed)}
    assert "boomd" in names and not names & {*HEAVY, "foxglove-sdk"}, names

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NOTIFY_SOCKET", "BOOMD_POLICY_DIR")}
    proc = subprocess.run([str(venv_python), "-I", "-c", WRAPPER, "run", "--max-cycles", "5"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["rc"] == 0
    assert "controller policy:default" in proc.stderr  # the packaged config's shipped policy ran
    imported = {m.split(".")[0] for m in report["modules"]}
    assert not imported & set(HEAVY + ("sim_bridge", "learn")), sorted(imported & set(HEAVY + ("sim_bridge", "learn")))
    assert "boomd.policy" in report["modules"] and "can" in imported
    assert list((tmp_path / "boomd-logs").glob("boomd-*.mcap")), "no MCAP log written"
    if not report["mdwe"]:
        print("PR_SET_MDWE unavailable on this kernel: MemoryDenyWriteExecute not exercised")


def test_the_install_places_config_unit_and_bring_up(installed):
    src, root, proc = installed
    config = yaml.safe_load((root / "etc" / "boomd" / "boomd.yaml").read_text())
    assert config["bus"]["interface"] == "socketcan" and config["bus"]["channel"] == "can0"
    unit = (root / "etc" / "systemd" / "system" / "boomd.service").read_text()
    assert unit == (src / "systemd" / "boomd.service").read_text()
    assert (root / "etc" / "systemd" / "network" / "80-can0.network").is_file()
    if shutil.which("systemctl"):
        wants = root / "etc" / "systemd" / "system" / "multi-user.target.wants" / "boomd.service"
        assert wants.is_symlink(), proc.stderr
    # The unit's ExecStart is the install's boomd: verify the unit against this install.
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed (Debian package systemd; scripts/test installs it on CI)")
    from test_systemd import exec_start_venv, verify_unit

    venv = exec_start_venv(unit)
    assert (root / venv.lstrip("/") / "bin" / "boomd").is_file()
    verify_unit(unit.replace(f"{venv}/bin/boomd", str(root / venv.lstrip("/") / "bin" / "boomd")))


def test_a_bench_install_on_vcan0(tmp_path, installed):
    """--channel vcan0: the unit waits for vcan0 and the bench's netdev and network files come along."""
    src, _, _ = installed
    root = tmp_path / "bench"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PYTHON"] = sys.executable
    proc = subprocess.run([str(src / "scripts" / "install-runtime"), "--prefix", str(root), "--channel", "vcan0",
                           "--no-enable"], env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    unit = (root / "etc" / "systemd" / "system" / "boomd.service").read_text()
    assert "sys-subsystem-net-devices-vcan0.device" in unit and "devices-can0.device" not in unit
    assert {p.name for p in (root / "etc" / "systemd" / "network").iterdir()} == {"80-vcan0.netdev", "80-vcan0.network"}
    assert yaml.safe_load((root / "etc" / "boomd" / "boomd.yaml").read_text())["bus"]["channel"] == "vcan0"
