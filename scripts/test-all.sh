#!/usr/bin/env bash
# Installs evs with its test extras (builds the Rust extension) and runs every test:
# the Rust core's tests (cargo, with and without std) and the Python suite (pytest), then the
# style gates (rustfmt, clippy, ruff, mypy). Fails on the first error.
set -euo pipefail
cd "$(dirname "$0")/.."
gate() {
    echo "== style gate: $*"
    "$@" || { echo "!! style gate failed: $*" >&2; exit 1; }
}
python3 -m pip install --upgrade --quiet pip
# An extension module left in the source tree by an earlier editable install or build, such as
# _core.cpython-311-x86_64-linux-gnu.so, would shadow the fresh _core.abi3.so (the import system
# prefers the version-specific suffix): remove every built extension, _core.abi3.so included,
# before installing; the install builds the current one.
find python/evs -maxdepth 1 \( -name '_core.*.so' -o -name '_core.*.pyd' \) -print -delete
python3 -m pip install --quiet -e '.[test]'
cargo test --locked --workspace --exclude evs-py --exclude evs-libm-check
# The embeddable core (README, "Embedding the core"); about 55 s on a cold target dir, 3 s
# warm. evs-core builds without std, and no package of that build enables a `std` feature.
# Its unit tests and the zero-allocation test pass in that configuration (on std's float
# math: test builds link std). The maps' derivations hold on libm's float math (evs-libm-check,
# run alone so that the std build is not unified in). The docs of both feature sets build
# without a warning.
cargo build --locked -p evs-core --no-default-features --features libm
no_std_graph=$(cargo tree --locked -p evs-core --no-default-features --features libm -e normal --prefix none -f '{p} [{f}]')
if grep -E '[[,]std[],_-]' <<<"$no_std_graph"; then
    echo 'error: the no_std build of evs-core enables std in the packages above' >&2
    exit 1
fi
cargo test --locked -p evs-core --no-default-features --features libm --lib --test no_heap
cargo test --locked -p evs-libm-check
RUSTDOCFLAGS='-D warnings' cargo doc --locked -p evs-core --no-deps --no-default-features --features libm
RUSTDOCFLAGS='-D warnings' cargo doc --locked -p evs-core --no-deps
python3 -m pytest -q

# Style gates, after the tests.
gate cargo fmt --all --check
# rustfmt leaves macro bodies, comments and string literals as written: no line over 100.
gate python3 scripts/check_line_length.py
gate cargo clippy --workspace --all-targets --locked -- -D warnings
gate ruff check .
gate ruff format --check .
gate mypy
echo "== all tests and style gates passed"
