"""Print the command of a README section (its first fenced block), so CI runs it as written.

python .ci/readme_command.py "Set up and run"
"""

from __future__ import annotations

import sys
from pathlib import Path


def command(readme: str, heading: str) -> str:
    lines = readme.splitlines()
    try:
        start = lines.index(f"## {heading}")
    except ValueError:
        raise SystemExit(f"README.md has no section '## {heading}'") from None
    fences = [i for i in range(start + 1, len(lines)) if lines[i].startswith("```")]
    if len(fences) < 2 or any(lines[i].startswith("## ") for i in range(start + 1, fences[0])):
        raise SystemExit(f"README.md: section '## {heading}' has no command block")
    body = [x for x in lines[fences[0] + 1 : fences[1]] if x.strip()]
    if len(body) != 1:
        raise SystemExit(f"README.md: section '## {heading}' should hold one command, not {len(body)} lines")
    return body[0]


if __name__ == "__main__":
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    print(command(readme, sys.argv[1]))
