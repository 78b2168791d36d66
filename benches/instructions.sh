#!/usr/bin/env bash
# Instructions per estimator step, counted by callgrind (reproducible on a
# shared, noisy machine, unlike wall time): (Ir at 3000 steps − Ir at 1000
# steps) / 2000, so start-up and model loading cancel.
#
#   cargo build --release -p physalpaca-benches --example step_loop
#   benches/instructions.sh target/release/examples/step_loop
#
# Compare two builds (e.g. before and after a change) by running it on each
# binary; the ratio is the change in work per step. Each configuration is
# counted on the portable kernels and on the path the program picks under
# valgrind (AVX2: valgrind hides AVX-512).
set -euo pipefail
bin=${1:?usage: benches/instructions.sh PATH/TO/step_loop}
ir() { valgrind --tool=callgrind --callgrind-out-file=/dev/null "$bin" "$@" 2>&1 | grep -oP "Collected : \K[0-9]+"; }
for cfg in "adaptive 1 f64" "adaptive 1 f32" "adaptive 16 f64" "alpaca 1 f64"; do
  for kernels in portable auto; do
    a=$(STEP_LOOP_KERNELS=$kernels ir $cfg 1000); b=$(STEP_LOOP_KERNELS=$kernels ir $cfg 3000)
    echo "$cfg, $kernels kernels: $(( (b - a) / 2000 )) instructions/step"
  done
done
# The noise shape's cost: the same step with Σ_ε at every state.
for cfg in "adaptive 1 f64" "adaptive 16 f64"; do
  a=$(STEP_LOOP_SHAPE=none ir $cfg 1000); b=$(STEP_LOOP_SHAPE=none ir $cfg 3000)
  echo "$cfg, auto kernels, no noise shape: $(( (b - a) / 2000 )) instructions/step"
done
