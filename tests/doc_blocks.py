"""The fenced code blocks of README.md and docs/*.md, as tests/test_docs.py runs them.

Every block carries a language tag, which says what the test does with it:

- ``python``: executed; the blocks of one file share one namespace, in order,
  as a doctest session does;
- ``sh``: run by bash (``set -euo pipefail``) with the virtualenv's commands
  first on PATH;
- ``json`` and ``toml``: parsed;
- ``text``: not code (a synopsis, a folder tree); not run;
- ``text output``: what the block before it prints, checked against what it
  printed (stdout and stderr as a terminal shows them, compared as doctest
  does with ELLIPSIS and NORMALIZE_WHITESPACE: ``...`` stands for any text,
  and line breaks count as spaces, so rich's wrapping at 80 columns does not
  matter).

A ``<name>`` placeholder in a python or sh block (``<dataset>``, ``<apm>``,
...) is filled by the test with a real path before the block runs, and in an
output block before it is compared: the docs show what a user types, the test
supplies what the user would have.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

RUN_LANGUAGES = ("python", "sh")
PARSE_LANGUAGES = ("json", "toml")
LANGUAGES = (*RUN_LANGUAGES, *PARSE_LANGUAGES, "text")

_FENCE = re.compile(r"^(?P<indent>\s*)(?P<fence>`{3,}|~{3,})(?P<info>[^`]*)$")
_PLACEHOLDER = re.compile(r"<([a-z][a-z0-9_-]*)>")


@dataclass(frozen=True)
class Block:
    path: Path
    line: int          # 1-based line of the opening fence
    language: str      # the info string's first word, "" when untagged
    text: str
    words: tuple[str, ...] = ()   # the info string's further words

    @property
    def is_output(self) -> bool:
        return self.language == "text" and "output" in self.words

    @property
    def where(self) -> str:
        return f"{self.path.name}:{self.line}"

    def placeholders(self) -> list[str]:
        return sorted(set(_PLACEHOLDER.findall(self.text)))

    def filled(self, values: dict[str, str], strict: bool = True) -> str:
        """The block with every placeholder replaced; KeyError names an unknown
        one (unless not ``strict``: printed text may hold ``<...>`` of its own)."""
        def replace(match: re.Match) -> str:
            name = match.group(1)
            if name not in values:
                if not strict:
                    return match.group(0)
                raise KeyError(f"{self.where}: no value for placeholder <{name}> "
                               f"(known: {', '.join(sorted(values))})")
            return values[name]

        return _PLACEHOLDER.sub(replace, self.text)


def blocks(path: Path) -> list[Block]:
    """Every fenced block of a Markdown file, in order (an unclosed fence is an error)."""
    found = []
    lines = path.read_text(encoding="utf-8").splitlines()
    index = 0
    while index < len(lines):
        match = _FENCE.match(lines[index])
        if match is None:
            index += 1
            continue
        fence, indent = match.group("fence"), len(match.group("indent"))
        start = index
        body = []
        index += 1
        while index < len(lines) and not lines[index].strip().startswith(fence):
            body.append(lines[index][indent:] if lines[index][:indent].isspace() else lines[index])
            index += 1
        if index == len(lines):
            raise ValueError(f"{path.name}:{start + 1}: code block is never closed")
        info = match.group("info").split()
        found.append(Block(path, start + 1, info[0] if info else "", "\n".join(body) + "\n",
                           tuple(info[1:])))
        index += 1
    return found


def documentation_files(repository: Path) -> list[Path]:
    return [repository / "README.md", *sorted((repository / "docs").glob("*.md"))]
