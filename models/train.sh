#!/usr/bin/env bash
# Retrains the shipped models: bash models/train.sh [class ...]   (default: mug vase bottle table)
#   KIND=baseline bash models/train.sh ...   the DeepSDF-style baselines of `shapemend eval`
#                                            (f alone, --no-break) as models/baseline-<class>.smm
#   PRESET=cpu-wide OUT=target/train bash models/train.sh mug   the preset comparison of
#                                            models/README.md (not shipped)
# One process per class, one worker thread each (results are deterministic for a given thread
# count), so four classes train side by side on two cores. Checkpoints and logs go to target/train/.
set -euo pipefail
bin=${SHAPEMEND:-target/release/shapemend}
[ -x "$bin" ] || cargo build --release --bin shapemend
mkdir -p target/train
classes=${*:-mug vase bottle table}
kind=${KIND:-shipped}
preset=${PRESET:-cpu}
out=${OUT:-models}
case "$kind" in
  shipped) extra=(); prefix="${PRESET:+$PRESET-}" ;;
  baseline) extra=(--no-break); prefix="baseline-${PRESET:+$PRESET-}" ;;
  *) echo "KIND must be shipped or baseline" >&2; exit 2 ;;
esac
for class in $classes; do
  "$bin" train --class "$class" --preset "$preset" "${extra[@]}" --shapes 32 --epochs 240 --samples 100000 \
    --shapes-per-batch 8 --points-per-shape 1024 --network-lr 1e-3 --code-lr 2e-3 --lr-halving 60 \
    --validation-shapes 3 --validate-every 40 \
    --checkpoint "target/train/$prefix$class.ckpt" --checkpoint-every 20 --threads 1 \
    --out "$out/$prefix$class.smm" > "target/train/$prefix$class.log" 2>&1 &
done
wait
tail -n 3 target/train/*.log
