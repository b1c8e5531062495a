"""Copy the results table of docs/reproduction.md (written by `granchaos study reproduction`) into
README.md between its `<!-- results:begin -->` and `<!-- results:end -->` markers, and the run
count into the section heading, so the README's numbers are the study's, never typed by hand.

    python3 scripts/readme_results.py [--check]     # --check: exit 1 if README.md is stale
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
HEADING = re.compile(r"^## Does it reproduce the paper\? \(shipped ensemble, \d+ pairs\)$", re.M)


def study_table(md: str) -> tuple[str, int]:
    """The table and the paragraph under it from the study markdown, and N."""
    n = int(re.search(r"\(N = (\d+) runs\)", md.splitlines()[0]).group(1))
    lines = md.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| quantity | paper"))
    end = start
    while end < len(lines) and lines[end].startswith("|"):
        end += 1
    note = lines[end + 1] if end + 1 < len(lines) and lines[end + 1].startswith("σ =") else ""
    return "\n".join(lines[start:end] + ["", note]).rstrip() + "\n", n


def updated_readme(readme: str, md: str) -> str:
    table, n = study_table(md)
    if BEGIN not in readme or END not in readme:
        sys.exit(f"README.md lacks the {BEGIN} / {END} markers")
    head, rest = readme.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    out = head + BEGIN + "\n" + table + END + tail
    return HEADING.sub(f"## Does it reproduce the paper? (shipped ensemble, {n} pairs)", out, count=1)


def main() -> int:
    readme_path = ROOT / "README.md"
    readme = readme_path.read_text()
    new = updated_readme(readme, (ROOT / "docs" / "reproduction.md").read_text())
    if "--check" in sys.argv[1:]:
        if new != readme:
            print("README.md's results table differs from docs/reproduction.md; run "
                  "python3 scripts/readme_results.py", file=sys.stderr)
            return 1
        return 0
    readme_path.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
