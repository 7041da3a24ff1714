#!/usr/bin/env bash
# Regenerates the committed fractured examples: one procedural shape per class, broken with a
# Dataset-1 fracture (5–20 % removed). Run from the repository root: bash examples/make.sh
# To keep the repository small only fractured.stl (the input a user has), restoration.stl (the
# ground truth of the missing piece) and fracture.json are kept; complete.stl and samples.bin come
# back by running the same `shapemend fracture` command into another directory.
# The shapes are test shapes (seed TEST_SEED_OFFSET + 11, see src/data/dataset.rs): no shipped
# model was trained on them.
set -euo pipefail
bin=${SHAPEMEND:-target/release/shapemend}
[ -x "$bin" ] || cargo build --release --bin shapemend
seed=1
shape_seed=$(( (2 << 32) + 11 ))
for class in mug bottle vase table chair cup; do
  tmp=$(mktemp -d)
  "$bin" generate --class "$class" --count 1 --seed "$shape_seed" --resolution 96 --out "$tmp"
  "$bin" fracture "$tmp/$class-0000.stl" --removed 0.05..0.20 --seed "$seed" --resolution 64 \
    --samples 20000 --out "examples/$class"
  rm -f "examples/$class/complete.stl" "examples/$class/samples.bin"
  rm -rf "$tmp"
  seed=$((seed + 1))
done
