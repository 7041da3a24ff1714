#!/usr/bin/env bash
# Retrains the shipped models: bash models/train.sh [class ...]   (default: mug vase bottle table)
# One process per class, one worker thread each (results are deterministic for a given thread
# count), so four classes train side by side on two cores. Checkpoints go to target/train/.
set -euo pipefail
bin=${SHAPEMEND:-target/release/shapemend}
[ -x "$bin" ] || cargo build --release --bin shapemend
mkdir -p target/train
classes=${*:-mug vase bottle table}
for class in $classes; do
  "$bin" train --class "$class" --preset cpu --shapes 32 --epochs 240 --samples 100000 \
    --shapes-per-batch 8 --points-per-shape 1024 --network-lr 1e-3 --code-lr 2e-3 --lr-halving 60 \
    --validation-shapes 3 --validate-every 40 \
    --checkpoint "target/train/$class.ckpt" --checkpoint-every 20 --threads 1 \
    --out "models/$class.smm" > "target/train/$class.log" 2>&1 &
done
wait
tail -n 3 target/train/*.log
