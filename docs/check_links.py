#!/usr/bin/env python3
"""Check the relative links and images of README.md and docs/*.md.

Every ``[text](target)`` and ``![alt](target)`` that is not a URL must name an existing file
(relative to the Markdown file), and a ``#fragment`` must match a heading of the target file,
turned into an anchor as GitHub does (lower case; punctuation except ``-`` and ``_``
dropped; spaces to ``-``; repeats numbered ``-1``, ``-2``). Links inside code blocks and
inline code are ignored. Exits 1 and lists the broken links if any.

    python3 docs/check_links.py
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


def strip_code(text: str) -> str:
    """Blank out fenced blocks, indented blocks and inline code, keeping line numbers."""
    out, fenced, prev_blank = [], False, True
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            out.append("")
            continue
        if fenced or (prev_blank and line.startswith("    ")):
            out.append("")
            # an indented block goes on while lines stay indented
            prev_blank = prev_blank and line.startswith("    ")
            continue
        prev_blank = not line.strip()
        out.append(re.sub(r"`[^`]*`", "", line))
    return "\n".join(out)


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    result = set()
    fenced = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        m = None if fenced else HEADING.match(line)
        if not m:
            continue
        slug = m.group(2).strip().lower()
        slug = re.sub(r"[^\w\- ]", "", slug)   # keep letters, digits, _, -, space
        slug = slug.replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        result.add(slug if n == 0 else f"{slug}-{n}")
    return result


def main() -> int:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    broken = []
    checked = 0
    for md in files:
        text = strip_code(md.read_text(encoding="utf-8"))
        for lineno, line in enumerate(text.splitlines(), 1):
            for m in LINK.finditer(line):
                target = m.group(1)
                if re.match(r"^[a-z][a-z0-9+.-]*:", target):    # http:, mailto:, …
                    continue
                checked += 1
                path_part, _, fragment = target.partition("#")
                dest = (md.parent / path_part).resolve() if path_part else md
                where = f"{md.relative_to(ROOT)}:{lineno}: {target}"
                if not dest.exists():
                    broken.append(f"{where}: no such file")
                elif fragment and dest.suffix == ".md" and fragment not in anchors(dest):
                    broken.append(f"{where}: no heading #{fragment} in {dest.relative_to(ROOT)}")
    for b in broken:
        print(b)
    print(f"{checked} relative links checked in {len(files)} files, {len(broken)} broken")
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
