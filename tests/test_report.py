"""`boomd report LOG -o DIR`: the PNG figures and one self-contained HTML page of a run."""

import base64
import re

import pytest

pytest.importorskip("matplotlib")

from boomd.can import OperatorCommand  # noqa: E402
from boomd.cli import main  # noqa: E402
from daemon_harness import Rig  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


def test_report_writes_the_figures_and_a_self_contained_page(tmp_path, model, capsys):
    r = Rig(tmp_path, model, log=True).open()
    try:
        r.until("IDLE", 5)
        r.operator(OperatorCommand.SEEK, 0)
        r.until("ALIGNED", 300)
        r.nodes.inject(3, "node_silent")
        r.cycle(3)
        r.daemon.shutdown("test")
    finally:
        r.close()
    out = tmp_path / "report"
    assert main(["report", str(r.daemon.log.path), "-o", str(out)]) == 0
    written = capsys.readouterr().out.split()
    names = {"positions.png", "rates.png", "errors.png", "cycle_time.png", "timeline.png", "report.html"}
    assert {p.rsplit("/", 1)[-1] for p in written} == names
    for name in names - {"report.html"}:
        data = (out / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 5000, name
    page = (out / "report.html").read_text()
    images = re.findall(r"<img alt='([^']+)' src='data:image/png;base64,([^']+)'>", page)
    assert len(images) == 5  # embedded: the page alone shows everything
    assert all(base64.b64decode(data).startswith(PNG) for _, data in images)
    assert "<td>N1</td>" in page and "FAULT" in page and "FEEDBACK_SILENT" in page


def test_report_refuses_a_log_without_cycles(tmp_path, capsys):
    from boomd.mcaplog import McapLog

    log = McapLog(tmp_path, {"x": {"a": "b"}})
    log.event(0, 2, "nothing else")
    log.close()
    assert main(["report", str(log.path), "-o", str(tmp_path / "out")]) == 2
    assert "no cycle record" in capsys.readouterr().err
