#!/usr/bin/env bash
# Every test of the project, from a fresh clone: installs what it needs,
# then runs formatting, lints, the Rust tests, the doc build and the no_std
# proof. `.ci/run` calls exactly this.
set -euo pipefail
cd "$(dirname "$0")"

step() { printf '\n== %s\n' "$*"; }

step "toolchain"
command -v cargo >/dev/null || { echo "cargo not found: install Rust (https://rustup.rs), rust-version >= 1.89" >&2; exit 1; }
for component in rustfmt clippy; do
  if ! cargo "${component/rustfmt/fmt}" --version >/dev/null 2>&1; then
    rustup component add "$component"
  fi
done
command -v gcc >/dev/null || { echo "gcc not found: the no_std check links the core into a C program" >&2; exit 1; }
cargo --version

step "cargo fmt --check"
cargo fmt --all --check
(cd crates/nostd-check && cargo fmt --check)

step "cargo clippy --all-targets -- -D warnings"
cargo clippy --workspace --all-targets -- -D warnings

step "cargo test"
cargo test --workspace --all-targets
cargo test --workspace --doc

step "cargo bench --no-run (the benches compile)"
cargo bench --workspace --no-run

step "the README's main command runs: cargo run --release --example identify"
identify_out=$(cargo run --release --quiet --example identify)
grep -q "change detection (K = 16" <<<"$identify_out"
tail -n 7 <<<"$identify_out"

step "cargo doc (warnings are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --quiet

step "no_std without alloc: staticlib with its own panic handler, linked into C"
crates/nostd-check/check.sh

step "Python: virtual environment, dependencies, pip install . (maturin)"
command -v python3 >/dev/null || { echo "python3 not found (>= 3.9 needed)" >&2; exit 1; }
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet "maturin>=1.9.4,<2" "numpy>=1.21" "pytest>=7" "mypy>=1.10" "scipy>=1.10"
.venv/bin/python -m pip install --quiet --force-reinstall --no-deps .
# A leftover extension from `maturin develop` would shadow nothing (tests
# import the installed package), but would confuse a reader: drop it.
rm -f python/physalpaca/_core.*.so

step "training package: torch (from PyPI, about 5 GB with its CUDA libraries), physalpaca-train"
.venv/bin/python -m pip install --quiet torch safetensors tqdm matplotlib
.venv/bin/python -m pip install --quiet --no-deps -e train

step "pytest: bindings, shipped models, Rust-torch parity"
PHYSALPACA_REQUIRE_TORCH=1 .venv/bin/python -m pytest tests -q

step "pytest: training package (tiny fits, loss, export)"
.venv/bin/python -m pytest train/tests -q

step "mypy.stubtest physalpaca._core"
.venv/bin/python -m mypy.stubtest physalpaca._core

step "all tests passed"
