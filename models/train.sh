#!/usr/bin/env bash
# Retrains the shipped models: bash models/train.sh [class ...]   (default: mug vase bottle table chair cup)
#   KIND=baseline bash models/train.sh ...   the DeepSDF-style baselines of `shapemend eval`
#                                            (f alone, --no-break) as models/baseline-<class>.smm
#   KIND=deepmend bash models/train.sh ...   the DeepMend column (preset deepmend-cpu) as
#                                            models/deepmend-<class>.smm
#   Both train with the class's own budget (class_flags), so the columns compare at equal steps.
#   KIND=large bash models/train.sh bottle cup   the large-break models models/<class>-large.smm
#                                            (Dataset-2 fractures, F at side 0.4 of the frame,
#                                            16,000 steps: 30-45 min on one thread; the table,
#                                            vase and chair would take their 0.05 skin cut, the
#                                            cup none; `table` makes the rejected large table)
#   PRESET=cpu-wide OUT=target/train bash models/train.sh mug   a preset comparison (not shipped)
#   THREADS=2 LANES=1 bash models/train.sh cup   the shipped cup (stop 23): one class on both cores,
#                                            439 s (the two threads sum in another order, so the
#                                            run differs from a one-thread run of the same recipe)
# Recipe (models/README.md; `shapemend train`'s defaults, TrainRecipe::SHIPPED): 256 procedural
# shapes per class with Dataset-1 fractures, 30k labelled samples each, 8 shapes x 1024 points
# per step, Adam 1e-3 / 2e-3 halved every 40 epochs, 125 epochs (4000 steps, 33M labelled
# points), 5 validation shapes every 25 epochs.
# One worker thread per class and two classes at a time (results are deterministic for a given
# thread count): 51-67 min each for the vase and the bottle, 11-19 min for the mug, the table and
# the chair (DeepMend's preset about twice that), see class_flags. Checkpoints every 10
# epochs and logs go to target/train/; a stopped run resumes with RESUME=1.
set -euo pipefail
bin=${SHAPEMEND:-target/release/shapemend}
[ -x "$bin" ] || cargo build --release --bin shapemend
mkdir -p target/train
classes=(${*:-mug vase bottle table chair cup})
kind=${KIND:-shipped}
preset=${PRESET:-cpu}
out=${OUT:-models}
lanes=${LANES:-2}
threads=${THREADS:-1}
case "$kind" in
  shipped) extra=(); prefix="${PRESET:+$PRESET-}" ;;
  baseline) extra=(--no-break); prefix="baseline-${PRESET:+$PRESET-}" ;;
  deepmend) extra=(); preset=deepmend-cpu; prefix="deepmend-" ;;
  large) extra=(--removed 0.45..0.55 --frame-side 0.4 --infer-starts 4); prefix="" ;;
  *) echo "KIND must be shipped, baseline, deepmend or large" >&2; exit 2 ;;
esac
suffix=""
[ "$kind" = large ] && suffix="-large"

resume=()
[ -n "${RESUME:-}" ] && resume=(--resume)
# Per-class departures from the recipe, chosen by measurement (models/README.md, "The recipe"):
# the vase and the bottle train 4x as long (16,000 steps; 8 validation shapes every 50 epochs),
# about 67 and 51 min on one thread; the mug, the table, the chair and the cup train 1024 shapes
# for 6144 steps (11-19 min); the table, the vase and the chair recommend the join's skin cut at depth 0.05
# to their restores (the vase and the chair since stop 19), the cup at 0.15 (since stop 22), the vase, the bottle, the chair and the cup
# four latent-fit starts. The baseline and DeepMend columns train with the same
# flags (the skin cut and the starts are ours only).
class_flags() {
  if [ "$kind" = large ]; then
    echo --shapes 1024 --epochs 125 --lr-halving 84 --validate-every 25 --validation-shapes 8
    case "$1" in table|vase|chair) echo --join-skin-depth 0.05 ;; esac
    return 0
  fi
  case "$1" in
    vase|bottle) echo --epochs 500 --lr-halving 125 --validate-every 50 --validation-shapes 8 ;;
    mug|table|chair|cup) echo --shapes 1024 --epochs 48 --lr-halving 32 --validate-every 12 --validation-shapes 8 ;;
  esac
  case "$kind:$1" in
    shipped:table|shipped:vase|shipped:chair) echo --join-skin-depth 0.05 ;;
    shipped:cup) echo --join-skin-depth 0.15 ;;
  esac
  case "$kind:$1" in shipped:vase|shipped:bottle|shipped:chair|shipped:cup) echo --infer-starts 4 ;; esac
  return 0
}
train_one() {
  local class=$1
  # The recipe is `shapemend train`'s defaults (TrainRecipe::SHIPPED in src/train/recipe.rs).
  # shellcheck disable=SC2046
  "$bin" train --class "$class" --preset "$preset" "${extra[@]}" $(class_flags "$class") \
    --checkpoint "target/train/$prefix$class$suffix.ckpt" --checkpoint-every 10 --threads "$threads" "${resume[@]}" \
    --out "$out/$prefix$class$suffix.smm" > "target/train/$prefix$class$suffix.log" 2>&1
}
running=0
for class in "${classes[@]}"; do
  train_one "$class" &
  running=$((running + 1))
  if [ "$running" -ge "$lanes" ]; then wait -n; running=$((running - 1)); fi
done
wait
for class in "${classes[@]}"; do tail -n 1 "target/train/$prefix$class$suffix.log"; done
