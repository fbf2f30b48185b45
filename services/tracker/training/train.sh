#!/usr/bin/env bash
# Train the target cascade (services/tracker/data/target_cascade.xml) from the project's own renders.
#
#   services/tracker/training/build_trainer.sh   # once: opencv_traincascade / opencv_createsamples (OpenCV 3.4)
#   services/tracker/training/train.sh           # dataset -> samples -> cascade -> copy -> evaluation
#
# Steps (all under $OUT, default <repo>/build/cascade, git-ignored):
#   1. make_dataset.py --split train   --seed $TRAIN_SEED   -> train/{pos/,bg/,info.dat,bg.txt,meta.json}
#      make_dataset.py --split heldout --seed $HELDOUT_SEED -> heldout/{frames/,heldout.json}
#      (kept when already there with the same seed; REGEN=1 renders them again)
#   2. opencv_createsamples -info train/info.dat -vec train/pos.vec (crops resized to the window)
#   3. opencv_traincascade -> $CASCADE_DIR/cascade.xml (default $OUT/cascade; emptied first)
#   4. copy to services/tracker/data/target_cascade.xml (COPY=0: leave it)
#   5. evaluate.py on the held-out set -> $CASCADE_DIR/eval.json (EVAL=0: skip)
#
# Parameters (environment; defaults are the shipped cascade's):
#   VIEW=all|oblique                 make_dataset.py --view: every view with square windows (the nadir
#                                    cascade), or the tracking view with upright 1:2 windows
#                                    (WIN_W=12 WIN_H=24, DEST=.../target_cascade_oblique.xml)
#   WIN_W, WIN_H                     window size (default WIN x WIN)
#   FEATURE=HAAR MODE=BASIC WIN=16   Haar-like features, upright only, square 16 x 16 window (the
#                                    target is seen from above in every orientation; a square window
#                                    suits the nadir search camera, and the crops are square)
#   POSITIVES=2200 BACKGROUNDS=1200  dataset: positive crops, target-free frames
#   NUM_POS=1900                     positives per stage (<= ~0.9 of the .vec: each stage may drop some)
#   NUM_NEG=4000                     negative windows per stage, mined from the background frames
#   STAGES=12 MIN_HIT=0.995 MAX_FA=0.5
#   THREADS=2 BUF_MB=1024            opencv_traincascade -numThreads, -precalc{Val,Idx}BufSize
#   TRAIN_SEED=1 HELDOUT_SEED=2      dataset seeds (must differ)
set -euo pipefail

SCRIPT_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REPO="$(cd "${SCRIPT_DIR}/../../.." && pwd)"
PY="${PYTHON:-${REPO}/.venv/bin/python}"
BIN="${OPENCV34_BIN:-${REPO}/.tools/opencv34/bin}"
OUT="${OUT:-${REPO}/build/cascade}"
FEATURE="${FEATURE:-HAAR}"
MODE="${MODE:-BASIC}"
WIN="${WIN:-16}"
WIN_W="${WIN_W:-${WIN}}"
WIN_H="${WIN_H:-${WIN}}"
VIEW="${VIEW:-all}"
POSITIVES="${POSITIVES:-2200}"
BACKGROUNDS="${BACKGROUNDS:-1200}"
NUM_POS="${NUM_POS:-1900}"
NUM_NEG="${NUM_NEG:-4000}"
STAGES="${STAGES:-12}"
MIN_HIT="${MIN_HIT:-0.995}"
MAX_FA="${MAX_FA:-0.5}"
THREADS="${THREADS:-2}"
BUF_MB="${BUF_MB:-1024}"
TRAIN_SEED="${TRAIN_SEED:-1}"
HELDOUT_SEED="${HELDOUT_SEED:-2}"
DEST="${DEST:-${REPO}/services/tracker/data/target_cascade.xml}"
NICE=(nice -n "${NICENESS:-10}")
export MUJOCO_GL="${MUJOCO_GL:-egl}"

log() { echo "[train] $*" >&2; }
[[ "${TRAIN_SEED}" != "${HELDOUT_SEED}" ]] || { log "TRAIN_SEED and HELDOUT_SEED must differ"; exit 1; }
for b in opencv_traincascade opencv_createsamples; do
  [[ -x "${BIN}/${b}" ]] || { log "${BIN}/${b} missing: run ${SCRIPT_DIR}/build_trainer.sh"; exit 1; }
done
mkdir -p "${OUT}"
OUT="$(cd "${OUT}" && pwd)"  # absolute: the trainer runs from inside it
CASCADE_DIR="${CASCADE_DIR:-${OUT}/cascade}"
T0=$(date +%s)

seed_of() {  # the seed recorded in a dataset's meta file, or nothing
  "${PY}" -c 'import json,sys; print(json.load(open(sys.argv[1]))["seed"])' "$1" 2>/dev/null || true
}

# 1. datasets
if [[ "${REGEN:-0}" == 1 || "$(seed_of "${OUT}/train/meta.json")" != "${TRAIN_SEED}" ]]; then
  rm -rf "${OUT}/train"
  log "rendering the training set (seed ${TRAIN_SEED}: ${POSITIVES} positives, ${BACKGROUNDS} backgrounds)"
  "${NICE[@]}" "${PY}" "${SCRIPT_DIR}/make_dataset.py" --split train --seed "${TRAIN_SEED}" --out "${OUT}/train" \
    --positives "${POSITIVES}" --backgrounds "${BACKGROUNDS}" --view "${VIEW}" > "${OUT}/train_meta.log"
fi
if [[ "${EVAL:-1}" == 1 ]] && [[ "${REGEN:-0}" == 1 || "$(seed_of "${OUT}/heldout/heldout.json")" != "${HELDOUT_SEED}" ]]; then
  rm -rf "${OUT}/heldout"
  log "rendering the held-out set (seed ${HELDOUT_SEED})"
  "${NICE[@]}" "${PY}" "${SCRIPT_DIR}/make_dataset.py" --split heldout --seed "${HELDOUT_SEED}" \
    --out "${OUT}/heldout" > "${OUT}/heldout_meta.log"
fi
T1=$(date +%s)

# 2. samples
NVEC=$(awk '{n += $2} END {print n}' "${OUT}/train/info.dat")  # "file count x y w h ..." lines
(( NUM_POS <= NVEC )) || { log "NUM_POS=${NUM_POS} > ${NVEC} positives"; exit 1; }
log "opencv_createsamples: ${NVEC} positives -> ${WIN_W}x${WIN_H}"
(cd "${OUT}/train" && "${NICE[@]}" "${BIN}/opencv_createsamples" -info info.dat -vec pos.vec -num "${NVEC}" \
  -w "${WIN_W}" -h "${WIN_H}" > "${OUT}/createsamples.log" 2>&1)

# 3. cascade
rm -rf "${CASCADE_DIR}" && mkdir -p "${CASCADE_DIR}" && CASCADE_DIR="$(cd "${CASCADE_DIR}" && pwd)"
ARGS=(-data "${CASCADE_DIR}" -vec "${OUT}/train/pos.vec" -bg "${OUT}/train/bg.txt"
      -numPos "${NUM_POS}" -numNeg "${NUM_NEG}" -numStages "${STAGES}" -w "${WIN_W}" -h "${WIN_H}"
      -featureType "${FEATURE}" -minHitRate "${MIN_HIT}" -maxFalseAlarmRate "${MAX_FA}"
      -precalcValBufSize "${BUF_MB}" -precalcIdxBufSize "${BUF_MB}" -numThreads "${THREADS}")
[[ "${FEATURE}" == HAAR ]] && ARGS+=(-mode "${MODE}")
log "opencv_traincascade ${ARGS[*]}"
(cd "${OUT}/train" && "${NICE[@]}" "${BIN}/opencv_traincascade" "${ARGS[@]}" > "${CASCADE_DIR}/traincascade.log" 2>&1) || {
  tail -20 "${CASCADE_DIR}/traincascade.log" >&2; exit 1; }
grep -aoE "acceptanceRatio +[0-9]+ : [0-9.e-]+|Training until now has taken [^\n]*" "${CASCADE_DIR}/traincascade.log" \
  | tail -4 >&2 || true
T2=$(date +%s)
log "times: datasets $((T1 - T0)) s, samples + cascade $((T2 - T1)) s, total $((T2 - T0)) s"

# 4. ship
if [[ "${COPY:-1}" == 1 ]]; then
  mkdir -p "$(dirname "${DEST}")"
  cp "${CASCADE_DIR}/cascade.xml" "${DEST}"
  log "copied to ${DEST}"
fi

# 5. held-out evaluation
if [[ "${EVAL:-1}" == 1 ]]; then
  "${NICE[@]}" "${PY}" "${SCRIPT_DIR}/evaluate.py" "${OUT}/heldout" --cascade "${CASCADE_DIR}/cascade.xml" \
    --json "${CASCADE_DIR}/eval.json"
fi
