"""The code in README.md and docs/*.md runs as written.

Conventions (also stated in README.md, "Layout"):
- The ```python blocks of one file run in order, as one script in a fresh interpreter, from an
  empty temporary directory: a block may use what an earlier block of the same file defined.
- A block with an ``if __name__ == "__main__":`` guard is a whole program: it runs alone, as
  its own ``__main__`` script (a process pool or Dask cluster it starts re-imports it, as it
  would a user's script), so it makes its own imports and definitions.
- No ``...`` placeholder stands in the code of a block (comments may say anything).
- Every line of a ```bash, ```sh or ```console block that runs an ``evs`` command runs too, in
  order, in one empty temporary directory per file. ``evs sweep`` runs with at most
  ``--n 2000`` (``--n 400`` when the line gives none) and without its progress bar.
"""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SHELLS = ("bash", "sh", "console", "shell")
#: `evs sweep` runs in this test with at most this many trajectories.
MAX_N = 2000
DEFAULT_N = 400


def blocks(path: Path) -> list[tuple[str, int, str]]:
    """(language, first line number, code) of every fenced block of a Markdown file."""
    found = []
    lang, start, body = None, 0, []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if lang is None:
            m = re.match(r"^```\s*([\w+-]*)", line)
            if m:
                lang, start, body = m.group(1).lower(), number + 1, []
        elif line.startswith("```"):
            found.append((lang, start, "\n".join(body) + "\n"))
            lang = None
        else:
            body.append(line)
    assert lang is None, f"{path.name}: the block opened at line {start - 1} is never closed"
    return found


def python_blocks(path: Path) -> list[tuple[int, str]]:
    return [(line, code) for lang, line, code in blocks(path) if lang == "python"]


def evs_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, command) of every shell line that runs evs."""
    lines = []
    for lang, start, code in blocks(path):
        if lang not in SHELLS:
            continue
        for offset, line in enumerate(code.splitlines()):
            command = line.strip().removeprefix("$ ")
            if re.match(r"evs(\s|$)", command):
                lines.append((start + offset, command))
    return lines


def scaled(command: str) -> str:
    """An `evs sweep` line with --n capped and no progress bar; other commands unchanged."""
    if not command.startswith("evs sweep"):
        return command
    head, hash_, comment = command.partition(" #")
    m = re.search(r"--n[ =](\d[\d_]*)", head)
    if m:
        n = min(int(m.group(1).replace("_", "")), MAX_N)
        head = head[: m.start()] + f"--n {n}" + head[m.end() :]
    else:
        head = head.rstrip() + f" --n {DEFAULT_N}"
    if "--no-progress" not in head:
        head = head.rstrip() + " --no-progress"
    return head + (hash_ + comment if hash_ else "")


def env() -> dict[str, str]:
    bindir = str(Path(sys.executable).parent)  # the `evs` script of this interpreter
    return {**os.environ, "MPLBACKEND": "Agg", "PATH": bindir + os.pathsep + os.environ["PATH"]}


WITH_PYTHON = [p for p in DOCS if python_blocks(p)]
WITH_EVS = [p for p in DOCS if evs_lines(p)]


def test_the_docs_hold_code_to_run() -> None:
    assert any(is_program(code) for _, code in python_blocks(ROOT / "docs" / "sweep.md"))
    names = {p.name for p in WITH_PYTHON}
    assert {"README.md", "sweep.md", "realism.md", "stacks.md", "safe_law.md"} <= names
    assert "README.md" in {p.name for p in WITH_EVS}


@pytest.mark.parametrize("path", DOCS, ids=lambda p: p.name)
def test_no_placeholder_in_python_blocks(path: Path) -> None:
    for line, code in python_blocks(path):
        tokens = tokenize.generate_tokens(io.StringIO(code).readline)
        for tok in tokens:
            assert not (tok.type == tokenize.OP and tok.string == "..."), (
                f"{path.name}:{line + tok.start[0] - 1}: a `...` placeholder in a python block"
            )


def is_program(code: str) -> bool:
    return re.search(r"^if __name__ == .__main__.:", code, re.MULTILINE) is not None


def scripts(path: Path) -> list[tuple[str, str]]:
    """(name, source) of the scripts a file's python blocks make: the blocks in sequence, and
    each guarded block alone."""
    sequence, programs = [], []
    for line, code in python_blocks(path):
        source = f"# ---- {path.name}, the block at line {line}\n{code}"
        if is_program(code):
            programs.append((f"{path.stem}_line{line}", source))
        else:
            sequence.append(source)
    return ([(f"{path.stem}_blocks", "\n".join(sequence))] if sequence else []) + programs


def run_script(name: str, source: str, cwd: Path) -> None:
    script = cwd / f"{name}.py"
    script.write_text(source, encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, str(script)],
        cwd=cwd,
        env=env(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, f"{name} failed:\n{proc.stderr[-4000:]}"


@pytest.mark.parametrize("path", WITH_PYTHON, ids=lambda p: p.name)
def test_python_blocks_run(path: Path, tmp_path: Path) -> None:
    for name, source in scripts(path):
        work = tmp_path / name
        work.mkdir()
        run_script(name, source, work)


@pytest.mark.parametrize("path", WITH_EVS, ids=lambda p: p.name)
def test_evs_commands_run(path: Path, tmp_path: Path) -> None:
    for line, command in evs_lines(path):
        proc = subprocess.run(
            ["bash", "-euo", "pipefail", "-c", scaled(command)],
            cwd=tmp_path,
            env=env(),
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert proc.returncode == 0, (
            f"{path.name}:{line}: `{command}` exited {proc.returncode}:\n{proc.stderr[-4000:]}"
        )


def test_scaling_of_sweep_commands() -> None:
    assert scaled("evs sweep a.toml --out o") == "evs sweep a.toml --out o --n 400 --no-progress"
    assert scaled("evs sweep a.toml --n 1000000 --out o  # big") == (
        "evs sweep a.toml --n 2000 --out o --no-progress # big"
    )
    assert (
        scaled("evs sweep a.toml --n 50 --no-progress") == "evs sweep a.toml --n 50 --no-progress"
    )
    assert scaled("evs paper --out figures") == "evs paper --out figures"


def test_readme_two_commands_are_the_ones_ci_runs() -> None:
    # .ci/run extracts the non-comment lines of this block and runs them: two, in this order.
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## The two commands", 1)[1].split("\n## ", 1)[0]
    block = section.split("```bash\n", 1)[1].split("```", 1)[0]
    commands = [c for c in block.splitlines() if c.strip() and not c.lstrip().startswith("#")]
    assert commands == [
        "python3 -m pip install . && evs paper --out figures",
        "bash scripts/test-all.sh",
    ]
    assert "## The two commands" in (ROOT / ".ci" / "run").read_text(encoding="utf-8")
