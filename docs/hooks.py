"""mkdocs hook: files of the repository outside docs/ that the pages link to (the studies'
figures, the example configs) are copied into the site under ``repo/`` and the links
rewritten, so that the pages read the same on GitHub and on the site and strict mode still
checks every link."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

_LINK = re.compile(r"(\]\()((?:\.\./)+)([^)#\s]+)")
_PREFIX = "repo"


def _targets(text: str, depth: int, root: Path) -> list[str]:
    return [
        rest
        for _, ups, rest in _LINK.findall(text)
        if len(ups) // 3 == depth + 1 and (root / rest).is_file()
    ]


def on_files(files: Files, config: Any) -> Files:
    docs = Path(config["docs_dir"])
    root = docs.parent
    seen: set[str] = set()
    for md in docs.rglob("*.md"):
        depth = len(md.relative_to(docs).parts) - 1
        seen.update(_targets(md.read_text(encoding="utf-8"), depth, root))
    for rest in sorted(seen):
        files.append(File.generated(config, f"{_PREFIX}/{rest}", abs_src_path=str(root / rest)))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    root = Path(config["docs_dir"]).parent
    depth = page.file.src_uri.count("/")

    def repl(m: re.Match[str]) -> str:
        open_, ups, rest = m.groups()
        if len(ups) // 3 != depth + 1 or not (root / rest).is_file():
            return m.group(0)
        return f"{open_}{'../' * depth}{_PREFIX}/{rest}"

    return _LINK.sub(repl, markdown)
