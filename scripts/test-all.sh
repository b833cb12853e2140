#!/usr/bin/env bash
# Installs evs with its test extras (builds the Rust extension) and runs every test:
# the Rust core's unit tests (cargo) and the Python suite (pytest). Fails on the first error.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --upgrade --quiet pip
python3 -m pip install --quiet -e '.[test]'
cargo test --locked --workspace --exclude evs-py
python3 -m pytest -q
