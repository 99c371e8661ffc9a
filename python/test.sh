#!/usr/bin/env bash
# Builds the Python package into a virtual environment and runs its tests.
#
# The venv (target/python-venv) gets maturin, pytest, numpy, gymnasium and ray (the sweep
# runner's engine, test_sweep.py) from the package index once; the wheel is built by maturin in
# release mode into the workspace's target/, so after `cargo build --release --workspace` (or
# `cargo test --release --workspace`) only the bindings crate is compiled again. The sweep's
# test runs the `dreamitate` binary, built here too (DREAMITATE_BIN names it).
# Usage: python/test.sh [pytest arguments]
set -euo pipefail
cd "$(dirname "$0")/.."

python=${PYTHON:-python3}
if ! command -v "$python" >/dev/null 2>&1; then
    echo "$python not found: install Python 3.9 or later (with venv and pip)" >&2
    exit 1
fi
venv=target/python-venv
if [ ! -x "$venv/bin/python" ]; then
    "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
    "maturin>=1.9,<2" "pytest>=7" "numpy>=1.21" "gymnasium>=1.0" "ray>=2.9,<3"

# The whole workspace's test build, which makes the binary as a dependency of its tests: after
# the README's `cargo test --release --workspace` it compiles nothing. (`cargo build -p
# dreamitate` would unify features for that package alone and recompile half the tree.)
cargo test --release --quiet --workspace --no-run
export DREAMITATE_BIN="$PWD/target/release/dreamitate"

wheels=target/python-wheels
rm -rf "$wheels"
# From python/, where pyproject.toml names the crate (tool.maturin.manifest-path).
(cd python && "../$venv/bin/maturin" build --release --out "../$wheels")
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --force-reinstall \
    --no-deps "$wheels"/dreamitate-*.whl

# Run from the tests folder so that `import dreamitate` finds the installed wheel, not the
# source folder python/dreamitate (which lacks the native module).
cd python/tests
exec "../../$venv/bin/python" -m pytest -q "$@"
