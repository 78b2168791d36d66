#!/usr/bin/env bash
# Builds the core as #![no_std] without alloc inside a staticlib, links it into
# a C program and runs it.
set -euo pipefail
cd "$(dirname "$0")"
cargo build --release --quiet
nm -u target/release/libphysalpaca_nostd_check.a 2>/dev/null | grep -E '__rust_alloc|__rdl_alloc|std::' && { echo "no_std check: the staticlib references an allocator or std" >&2; exit 1; }
gcc -O1 -Wl,--gc-sections -o target/check check.c target/release/libphysalpaca_nostd_check.a
./target/check
