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
# Disk: a clean-clone run stopped in the wheel build with "No space left on
# device" (exit 101, 699 s in). Incremental caches and full debug info are
# most of a debug target folder and serve no test: both are off here unless
# the caller sets them. What is free is printed, so a failure can be read.
export CARGO_INCREMENTAL="${CARGO_INCREMENTAL:-0}"
export CARGO_PROFILE_DEV_DEBUG="${CARGO_PROFILE_DEV_DEBUG:-line-tables-only}"
df -h . | tail -n 1 | awk '{print "disk: " $4 " free of " $2}'

step "cargo fmt --check"
cargo fmt --all --check
(cd crates/nostd-check && cargo fmt --check)
(cd fuzz && cargo fmt --check)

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
# The no_std build (what an embedded user reads): no links to std-only items.
RUSTDOCFLAGS="-D warnings" cargo doc -p physalpaca --no-default-features --no-deps --quiet

step "cargo package -p physalpaca: the models ship, the training curves do not, the package builds"
package_files=$(cargo package -p physalpaca --allow-dirty --list)
for model in crates/physalpaca/weights/*.safetensors; do
  grep -qx "weights/${model##*/}" <<<"$package_files" || { echo "$model is not in the package" >&2; exit 1; }
done
if grep -E '\.(csv|png)$' <<<"$package_files"; then echo "training curves or plots in the package" >&2; exit 1; fi
cargo package -p physalpaca --allow-dirty --quiet

step "the fuzz targets compile (cargo-fuzz runs them on nightly: fuzz/README.md)"
(cd fuzz && cargo check --quiet)

step "no_std without alloc: staticlib with its own panic handler, linked into C"
crates/nostd-check/check.sh

step "no_std for a Cortex-M4F (thumbv7em-none-eabihf, f32; docs/design.md#kernel-paths)"
grep -qx thumbv7em-none-eabihf <<<"$(rustup target list --installed)" || rustup target add thumbv7em-none-eabihf
(cd crates/nostd-check && RUSTFLAGS="-C target-cpu=cortex-m4" \
  cargo build --release --quiet --target thumbv7em-none-eabihf --target-dir target/thumb)

step "kernel paths: every dispatched kernel was inlined (no call of a software fma)"
cargo build --release --quiet -p physalpaca-benches --example step_loop
# Disassembled once into a file: `grep -q` on a pipe would end objdump
# early, and pipefail would count that as a failure.
disassembly=$(mktemp)
objdump -d --no-show-raw-insn target/release/examples/step_loop > "$disassembly"
if grep -E 'call.*<(fma|fmaf)(@plt)?>' "$disassembly"; then
  echo "a kernel on a dispatched path calls fma(): something under simd::dispatch is not #[inline(always)]" >&2
  exit 1
fi
grep -qE 'vfmadd[0-9]+pd.*%zmm' "$disassembly" \
  || { echo "no AVX-512 fused multiply-adds in the release binary" >&2; exit 1; }
# The force-space step runs under the same dispatch. A call of a software
# fma can go through a pointer, which the grep above does not see, so this
# one asks that no fma() be linked in at all (one was, 12% of the step's
# instructions, in an experiment whose per-hypothesis update was not
# #[inline(always)]: 116dc15, reverted).
cargo build --release --quiet -p physalpaca-benches --example force_rows
objdump -d --no-show-raw-insn target/release/examples/force_rows > "$disassembly"
if grep -E '^[0-9a-f]+ <(fma|fmaf)>:' "$disassembly"; then
  echo "the force-space step links a software fma(): something under simd::dispatch is not #[inline(always)]" >&2
  exit 1
fi
rm -f "$disassembly"

step "Python: virtual environment, dependencies, the abi3 wheel (maturin build --release), installed"
command -v python3 >/dev/null || { echo "python3 not found (>= 3.9 needed)" >&2; exit 1; }
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet "maturin>=1.9.4,<2" "numpy>=1.21" "pytest>=7" "mypy>=1.10" "scipy>=1.10"
# The extension is compiled once, into the wheel that would be published;
# every Python check below runs that wheel.
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
.venv/bin/maturin build --release --quiet --out "$scratch/wheel"
wheels=("$scratch"/wheel/*.whl)
[ "${#wheels[@]}" -eq 1 ] || { echo "expected one wheel, got: ${wheels[*]}" >&2; exit 1; }
wheel=${wheels[0]}
echo "$(basename "$wheel") ($(du -k "$wheel" | cut -f1) KiB)"
# One wheel for every CPython >= 3.9 (pyo3 feature abi3-py39), and a stripped
# extension ([tool.maturin] strip = true): unstripped it is about 12 MB;
# stripped 4.40 MB since the learned force-space estimator (4 bounds K of
# a 13-parameter posterior), below 4 MB before it.
case "$(basename "$wheel")" in
  physalpaca-*-cp39-abi3-*.whl) ;;
  *) echo "not an abi3 (cp39-abi3) wheel: $(basename "$wheel")" >&2; exit 1 ;;
esac
.venv/bin/python - "$wheel" <<'EOF'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).infolist()
(so,) = [i for i in names if i.filename.startswith("physalpaca/_core.") and i.filename.endswith(".so")]
print(f"{so.filename}: {so.file_size} bytes")
assert so.filename == "physalpaca/_core.abi3.so", so.filename
assert so.file_size < 6_000_000, f"{so.filename} is {so.file_size} bytes: not stripped?"
EOF
.venv/bin/python -m pip install --quiet --force-reinstall --no-deps "$wheel"
# A leftover extension from `maturin develop` would shadow nothing (tests
# import the installed package), but would confuse a reader: drop it.
rm -f python/physalpaca/_core.*.so

step "the wheel alone: a fresh venv, no Rust on PATH, numpy from PyPI, a few updates"
# Only what pip needs to reach the index goes through `env -i`.
smoke_env=(PATH=/usr/bin:/bin HOME="$HOME")
for var in http_proxy https_proxy no_proxy HTTP_PROXY HTTPS_PROXY NO_PROXY SSL_CERT_FILE SSL_CERT_DIR \
           PIP_INDEX_URL PIP_EXTRA_INDEX_URL PIP_CERT PIP_FIND_LINKS PIP_DEFAULT_TIMEOUT; do
  [ -z "${!var:-}" ] || smoke_env+=("$var=${!var}")
done
if env -i "${smoke_env[@]}" bash -c 'command -v cargo || command -v rustc'; then
  echo "cargo or rustc on PATH=/usr/bin:/bin: the wheel would not be tested without Rust" >&2; exit 1
fi
smoke_python=$(python3 -c 'import sys; print(sys.executable)')
env -i "${smoke_env[@]}" "$smoke_python" -m venv "$scratch/venv"
env -i "${smoke_env[@]}" "$scratch/venv/bin/python" -m pip install --quiet --disable-pip-version-check "$wheel"
(cd "$scratch" && env -i "${smoke_env[@]}" venv/bin/python - "$wheel" <<'EOF'
import math, os, sys
import numpy as np, physalpaca
assert "-cp39-abi3-" in os.path.basename(sys.argv[1]), sys.argv[1]
assert physalpaca.__file__.startswith(sys.prefix), physalpaca.__file__
plant = physalpaca.CartPole(pole_mass=0.25, pole_length=0.7, dt=0.05, substeps=4)
forces = 5.0 * np.sin(0.7 * np.arange(60))
states = plant.rollout([0.0, 0.0, 0.3, 0.0], forces)
est = physalpaca.Estimator.pretrained("adaptive")
for k in range(60):
    u = est.update(states[k], forces[k], states[k + 1])
    assert math.isfinite(u.log_likelihood), (k, u.log_likelihood)
m_p, l = u.params_mean
assert abs(m_p - 0.25) < 0.1 and abs(l - 0.7) < 0.2, (m_p, l)
import pickle
again = pickle.loads(pickle.dumps(est))
assert again.count == est.count == 60 and again.state_bytes() == est.state_bytes()
print(f"Python {sys.version.split()[0]}, numpy {np.__version__}: m_p = {m_p:.3f}, l = {l:.3f} (true 0.25, 0.7)")
EOF
)

step "training package: torch (from PyPI, about 5 GB with its CUDA libraries), physalpaca-train"
# The download is large: resume interrupted files, and retry the whole
# install twice (a clean-clone run at 348c9f1 stopped here with pip
# reporting an interrupted download, on a machine whose disk was filling).
for attempt in 1 2 3; do
  if .venv/bin/python -m pip install --quiet --resume-retries 10 torch safetensors tqdm matplotlib; then
    break
  fi
  [ "$attempt" -lt 3 ] || { echo "pip could not install torch after 3 attempts" >&2; exit 1; }
  echo "pip install failed (attempt $attempt of 3); retrying" >&2
done
.venv/bin/python -m pip install --quiet --no-deps -e train

step "pytest: bindings, shipped models, Rust-torch parity"
PHYSALPACA_REQUIRE_TORCH=1 .venv/bin/python -m pytest tests -q

step "pytest: training package (tiny fits, loss, export)"
.venv/bin/python -m pytest train/tests -q

step "mypy.stubtest physalpaca._core"
.venv/bin/python -m mypy.stubtest physalpaca._core

df -h . | tail -n 1 | awk '{print "disk at the end: " $4 " free of " $2}'
step "all tests passed"
