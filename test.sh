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

step "cargo doc (warnings are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --quiet

step "no_std without alloc: staticlib with its own panic handler, linked into C"
crates/nostd-check/check.sh

step "all tests passed"
