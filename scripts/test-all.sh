#!/usr/bin/env bash
# Installs evs with its test extras (builds the Rust extension) and runs every test:
# the Rust core's tests (cargo, with and without std) and the Python suite (pytest). Fails on
# the first error.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --upgrade --quiet pip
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
