"""Fails if a tracked Rust file has a line over 100 characters.

rustfmt wraps code to 100 columns but leaves macro bodies (`proptest!`), comments and string
literals as written; this gate covers them. Counts Unicode characters, not bytes.
Prints each offending `file:line: length` and exits 1; exits 0 when none.
"""

import subprocess
import sys
from pathlib import Path

MAX = 100


def main() -> int:
    root = Path(__file__).resolve().parent.parent
    files = subprocess.run(
        ["git", "ls-files", "-z", "*.rs"], cwd=root, capture_output=True, text=True, check=True
    ).stdout.split("\0")
    bad = 0
    for name in filter(None, files):
        text = (root / name).read_text(encoding="utf-8")
        for number, line in enumerate(text.split("\n"), start=1):
            if len(line) > MAX:
                print(f"{name}:{number}: {len(line)} characters > {MAX}")
                bad += 1
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
