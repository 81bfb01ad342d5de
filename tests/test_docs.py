"""The documentation's links and quick start: a newcomer follows them, so none may be broken.

Every relative link in README.md and docs/*.md must point at a file of the repository, and a
`#fragment` at a heading of that file (GitHub's anchor rules). The README's quick start must
name the two scripts CI and newcomers run.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^(```|~~~)")


def doc_pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def prose_lines(text: str, keep_code: bool = False):
    """(line number, line) outside fenced code blocks; inline code removed unless keep_code."""
    fenced = False
    for n, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line.lstrip()):
            fenced = not fenced
            continue
        if not fenced:
            yield n, line if keep_code else re.sub(r"`[^`]*`", "", line)


def links(text: str) -> list[tuple[int, str]]:
    out = []
    for n, line in prose_lines(text):
        for m in LINK.finditer(line):
            out.append((n, m.group(1) or m.group(2)))
    return out


def anchor(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"`", "", heading.strip()).lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for _, line in prose_lines(path.read_text(encoding="utf-8"), keep_code=True):
        m = re.match(r"#{1,6}\s+(.*)", line)
        if not m:
            continue
        base = anchor(m.group(1))
        k = seen.get(base, 0)
        seen[base] = k + 1
        out.add(base if k == 0 else f"{base}-{k}")
    return out


def broken_links(page: Path) -> list[str]:
    """'page:line: target (why)' for every relative link that leads nowhere."""
    problems = []
    for n, target in links(page.read_text(encoding="utf-8")):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, mailto: — not ours to check
            continue
        path_part, _, fragment = target.partition("#")
        dest = page if not path_part else (page.parent / path_part)
        where = f"{page.relative_to(ROOT) if page.is_relative_to(ROOT) else page}:{n}: {target}"
        if not dest.exists():
            problems.append(f"{where} (no such file)")
        elif fragment and dest.suffix == ".md" and fragment not in anchors(dest):
            problems.append(f"{where} (no heading #{fragment} in {dest.name})")
        elif not dest.resolve().is_relative_to(ROOT) and page.is_relative_to(ROOT):
            problems.append(f"{where} (outside the repository)")
    return problems


@pytest.mark.parametrize("page", doc_pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_points_at_a_file(page):
    assert links(page.read_text(encoding="utf-8")) or page.name != "index.md", "docs/index.md links nowhere"
    assert broken_links(page) == []


def test_the_docs_skeleton_is_there():
    names = {p.name for p in doc_pages()}
    for page in ("index.md", "specification.md", "daemon.md", "protocol.md", "sim-bridge.md", "training.md",
                 "results.md", "testing.md"):
        assert page in names, f"docs/{page} is missing"
    index = (ROOT / "docs" / "index.md").read_text(encoding="utf-8")
    linked = {Path(t.partition("#")[0]).name for _, t in links(index)}
    for page in sorted(names - {"README.md", "index.md"}):
        assert page in linked, f"docs/index.md does not link docs/{page}"


def test_a_broken_link_and_a_missing_heading_are_caught(tmp_path):
    (tmp_path / "there.md").write_text("# A heading: with `code`\n")
    page = tmp_path / "page.md"
    page.write_text("[ok](there.md#a-heading-with-code) [gone](missing.md)\n"
                    "[bad anchor](there.md#nope)\n```\n[in code](ignored.md)\n```\n")
    problems = broken_links(page)
    assert len(problems) == 2
    assert "missing.md (no such file)" in problems[0]
    assert "no heading #nope" in problems[1]


def test_readme_quick_start_names_the_demo_and_the_test_scripts():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"^## Quick start\n(.*?)(?=^## )", readme, re.S | re.M)
    assert m, "README.md has no '## Quick start' section"
    block = re.search(r"```sh\n(.*?)```", m.group(1), re.S)
    assert block, "the quick start has no sh code block"
    commands = [line.split("#")[0].strip() for line in block.group(1).splitlines() if line.strip()]
    assert commands == ["./scripts/demo", "./scripts/test"]
    for script in ("scripts/demo", "scripts/test"):
        assert os.access(ROOT / script, os.X_OK), f"{script} is not an executable file"
    # CI runs the quick start's test command.
    assert "scripts/test" in (ROOT / ".ci" / "run").read_text(encoding="utf-8")


def test_the_daemon_page_names_every_key_of_the_packaged_config():
    """docs/daemon.md's configuration table is where a field engineer looks a key up: every section
    and key of the packaged boomd/data/boomd.yaml must be in it (`a_deg/_mm` names both)."""
    import yaml

    config = yaml.safe_load((ROOT / "boomd" / "data" / "boomd.yaml").read_text())
    doc = re.sub(r"`(\w+)_(\w+)/_(\w+)`", r"`\1_\2` `\1_\3`", (ROOT / "docs" / "daemon.md").read_text())
    missing = [f"{section}.{key}" if key else section
               for section, body in config.items()
               for key in ([None] + list(body) if isinstance(body, dict) else [None])
               if f"`{key or section}`" not in doc]
    assert not missing, f"docs/daemon.md does not name: {', '.join(missing)}"
