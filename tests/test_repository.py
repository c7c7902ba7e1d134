"""The repository's own text: a short front door, and nothing that narrates how it was made."""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Words that tell of development history, machines or the tracker rather than the product.
TELLTALE = re.compile(
    r"\b(?:VMs?|development (?:VM|machine|history)|this session|earlier session|previous session|until now"
    r"|issue\s*#?\d+|issues?\s+#\d+|lost with the|arrives with the|commit [0-9a-f]{7,40})\b"
    r"|(?<![\w&/])#\d{1,3}\b",
    re.IGNORECASE,
)
#: Where the check reads: every tracked or new text file but the changelog's own history.
SUFFIXES = {".py", ".md", ".toml", ".cff", ".json", ".js", ".html", ".css", ".txt", ".cfg", ".yml", ".yaml"}


def _text_files() -> list[Path]:
    out = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split("\n")
    files = [ROOT / name for name in out if name]
    return [f for f in files if f.suffix in SUFFIXES and f.is_file() and f.name != "test_repository.py"]


def test_the_readme_is_a_front_door():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.encode()) <= 12_000, f"README.md is {len(readme.encode())} bytes; move detail into docs/"
    for needed in ("## Set-up", "web_assets/screenshot.png", "docs/", "LICENSE", "CITATION.cff", "python -m pytest"):
        assert needed in readme, needed


def test_the_readme_links_lead_to_files_in_the_repository():
    readme = (ROOT / "README.md").read_text()
    for target in re.findall(r"\]\(([^)#:]+)\)", readme):
        assert (ROOT / target).exists(), f"README.md links to {target}, which does not exist"


def test_no_file_narrates_development_history_or_names_tracker_issues():
    hits = []
    for f in _text_files():
        for n, line in enumerate(f.read_text(errors="replace").splitlines(), 1):
            m = TELLTALE.search(line)
            if m:
                hits.append(f"{f.relative_to(ROOT)}:{n}: {m.group(0)!r} in {line.strip()[:100]}")
    assert not hits, "development narrative found:\n" + "\n".join(hits)


def test_the_telltale_check_catches_what_it_is_for():
    for line in (
        "measured on the earlier VM",
        "see issue 4",
        "fixed in commit 8b7e6b8",
        "as of #12",
        "the web UI arrives with the teleop issue",
        "numbers from this session",
    ):
        assert TELLTALE.search(line), line
    for line in ("a ControlSession", "the operator's session on the page", "color #ff8800", "`&#8203;`"):
        assert not TELLTALE.search(line), line
