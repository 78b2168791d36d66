#!/usr/bin/env bash
# Ships a fitted file as shipped model NAME: copies FIT (and its .csv/.png
# training curve) to crates/physalpaca/weights/NAME.*, rewrites its recorded
# command's --out to the shipped path (export.restamp: the tensors unchanged),
# then fits what is fitted after training, in order (train/README.md):
# noise-form (a scaled-likelihood file), noise-shape, and physical-floor (a
# model with a physical block), with the figures of docs/figures/.
#
#     train/scripts/ship.sh NAME FIT.safetensors
#
# Run from the repository root with physalpaca-train installed; rebuild the
# wheel afterwards (the models are compiled into it).
set -euo pipefail
name=$1 fit=$2
dst=crates/physalpaca/weights/$name.safetensors
[[ -f $fit ]] || { echo "FIT: $fit not found" >&2; exit 2; }
cp "$fit" "$dst"
for ext in csv png; do
  [[ -f ${fit%.safetensors}.$ext ]] && cp "${fit%.safetensors}.$ext" "crates/physalpaca/weights/$name.$ext"
done
python -c "from physalpaca_train import export; export.restamp('$dst', out='$dst')"
meta=$(python -c "from physalpaca_train import export; m = export.read_metadata('$dst'); print(m.get('noise_model', 'known'), m['variant'])")
read -r noise variant <<<"$meta"
if [[ $noise == scaled ]]; then
  physalpaca-train noise-form --weights "$dst" --plot "docs/figures/noise_form_$name.png"
fi
physalpaca-train noise-shape --weights "$dst"
if [[ $variant == adaptive* ]]; then
  physalpaca-train physical-floor --weights "$dst" --plot "docs/figures/physical_floor_$name.png"
fi
