#!/usr/bin/env bash
# The main job (`make demo`): generate a small SimScenes dataset -> train ViP3D on it -> run it online
# over the val scenes -> evaluate -> a rerun recording and pictures. Everything lands in runs/demo/.
#
# Resumable: each finished stage leaves runs/demo/.done-<stage> and is skipped on the next run;
# an interrupted generation or training picks up where it stopped. `rm -r runs/demo` starts afresh.
# Sizes (environment variables): DEMO_SCENES (16), DEMO_PRESET (cpu-small), DEMO_STEPS (250, the
# training steps and the schedule's length: warm-up is a tenth of it; a step budget gives the same
# model on any host, ~9 min at 2.1 s per step on the slowest 2-core AVX2 host seen), DEMO_MINUTES
# (30, only a safety cap on the training time: a 7-minute cap left a slow host's model with 166
# steps, none of its boxes scoring above the birth score), DEMO_FROZEN (1: the shipped weights'
# backbone and FPN stay frozen, `vip3d train --freeze-backbone`, 1.8x the steps per minute; 0: they
# train too), DEMO_WORKERS (2), DEMO_THREADS (2, torch
# threads of training and prediction: the demo expects the machine to itself), DEMO_SEED (0),
# DEMO_INIT (weights/perception-cpu-small-cues.pt, the shipped perception weights the model starts
# from; "none" trains from scratch), DEMO_OUT (runs/demo).
set -euo pipefail
cd "$(dirname "$0")/.."
export PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-osmesa}
export PATH="$PWD/.venv/bin:$PATH"

OUT=${DEMO_OUT:-runs/demo}
SCENES=${DEMO_SCENES:-16}
PRESET=${DEMO_PRESET:-cpu-small}
MINUTES=${DEMO_MINUTES:-30}
STEPS=${DEMO_STEPS:-250}
FROZEN=${DEMO_FROZEN:-1}
WORKERS=${DEMO_WORKERS:-2}
THREADS=${DEMO_THREADS:-2}
SEED=${DEMO_SEED:-0}
INIT=${DEMO_INIT:-weights/perception-cpu-small-cues.pt}
DATA=$OUT/data
RUN=$OUT/train
RESULTS=$OUT/results.json
METRICS=$OUT/metrics.json
RECORDING=$OUT/demo.rrd
PICTURES=$OUT/pictures
mkdir -p "$OUT"
START=$(date +%s)

# Finished stages are only reused under the settings that made them.
SETTINGS="scenes=$SCENES preset=$PRESET minutes=$MINUTES steps=$STEPS frozen=$FROZEN seed=$SEED init=$INIT"
if [ -f "$OUT/.settings" ] && [ "$(cat "$OUT/.settings")" != "$SETTINGS" ]; then
  echo "demo: error: $OUT was made with '$(cat "$OUT/.settings")', not '$SETTINGS'; rm -r $OUT or set DEMO_OUT" >&2
  exit 2
fi
echo "$SETTINGS" > "$OUT/.settings"

done_already() { [ -f "$OUT/.done-$1" ] && echo "[demo] $1: already done, skipped (rm $OUT/.done-$1 to redo)"; }
finished() { touch "$OUT/.done-$1"; echo "[demo] $1: done ($(( $(date +%s) - START )) s since start)"; }

echo "[demo] 1/5 generate $SCENES scenes (preset mini, seed $SEED) -> $DATA"
if ! done_already generate; then
  simscenes generate --out "$DATA" --scenes "$SCENES" --seed "$SEED" --preset mini --workers "$WORKERS"
  simscenes validate "$DATA"
  finished generate
fi

frozen_note=""; [ "$INIT" != none ] && [ "$FROZEN" = 1 ] && frozen_note=", backbone + FPN frozen"
echo "[demo] 2/5 train $PRESET for $STEPS steps (at most $MINUTES min) from ${INIT}${frozen_note} -> $RUN"
if ! done_already train; then
  start=()  # a new run starts from the perception weights; an interrupted one resumes
  [ "$INIT" != none ] && start=(--init "$INIT")
  [ "$INIT" != none ] && [ "$FROZEN" = 1 ] && start+=(--freeze-backbone)
  [ -f "$RUN/checkpoint.pt" ] && start=(--resume)  # a frozen run stays frozen (its init.json)
  # The presets' warm-up (200 steps for cpu-small) is sized for long runs; no validation passes.
  # From the perception weights the preset's birth / miss scores serve (measured on the demo's model:
  # val EPA +0.109 at cpu-small's 0.45 / 0.35 against -0.076 at 0.25 / 0.2, results/settings.md
  # #rules-on-pretrained). From scratch, a few minutes' model scores below them (it peaks near 0.3 on
  # sqrt(class x quality)): lower scores let its tracks into the recording.
  rules=()
  [ "$INIT" = none ] && rules=(--set model.track_rules.birth_score=0.25 --set model.track_rules.miss_score=0.2)
  vip3d train --data "$DATA" --preset "$PRESET" --out "$RUN" --set train.warmup_steps=$(( STEPS / 10 )) \
    --set train.val_every=0 "${rules[@]}" \
    --seed "$SEED" --max-steps "$STEPS" --max-minutes "$MINUTES" --threads "$THREADS" "${start[@]}"
  finished train
fi

echo "[demo] 3/5 predict online over the val scenes -> $RESULTS"
if ! done_already predict; then
  vip3d predict --data "$DATA" --checkpoint "$RUN/checkpoint.pt" --split val --out "$RESULTS" --threads "$THREADS"
  finished predict
fi

echo "[demo] 4/5 evaluate -> $METRICS"
if ! done_already eval; then
  vip3d eval --results "$RESULTS" --data "$DATA" --split val --out "$METRICS"
  finished eval
fi

echo "[demo] 5/5 recording and pictures -> $RECORDING, $PICTURES/"
if ! done_already look; then
  vip3d visualize --data "$DATA" --results "$RESULTS" --metrics "$METRICS" -o "$RECORDING" \
    --png-dir "$PICTURES" --keyframes mid
  finished look
fi

echo
echo "[demo] finished in $(( $(date +%s) - START )) s. Outputs under $OUT/:"
echo "  dataset     $DATA  (nuScenes layout; look at a scene: simscenes view $DATA -o scene.rrd)"
echo "  checkpoint  $RUN/checkpoint.pt  (training curve: $RUN/metrics.jsonl)"
echo "  results     $RESULTS"
echo "  metrics     $METRICS  and ${METRICS%.json}.md:"
[ -f "${METRICS%.json}.md" ] && sed 's/^/    /' "${METRICS%.json}.md"
echo "  recording   $RECORDING  (open it with: rerun $RECORDING)"
echo "  pictures    $(ls "$PICTURES"/*.png 2>/dev/null | tr '\n' ' ')"
