#!/usr/bin/env bash
# Does a policy trained from an uncompensated wrist sensor's recordings, after calibrate-ft's
# compensation, do as well as one trained from clean recordings?  box_flip, the reduced schedule.
#
#   results/sensor/run.sh WORK [STAGES]     (from the repository root; STAGES default "all")
#
# Stages (each skipped when its output exists): record calibrate ingest compare check train eval deployed report;
# "control" (not in "all") ingests the biased demos with the sensor's true parameters instead of the
# tare's fit (dataset "truthcal"): the clean dataset bit for bit, the sim's own offset cancelling.
# TRAIN_SETS (default "clean compensated uncompensated") picks the datasets trained and evaluated;
# MAX_STEPS (default 2000, the reduced schedule's) shortens every training alike; TRAIN_SEED (default 0)
# is irdp-train's --seed (a seed other than 0 gets its own runs/ and eval/ folders, NAME_sSEED).
# "deployed" evaluates each policy through the recordings' biased sensor, corrected as its training data
# were (clean and compensated: ft.yaml; uncompensated: moved to the TCP only) into eval_deployed/.
# "shift" (not in "all"; after "control") splits the compensated policy's residual: through the same sensor,
# calibrations that show it the clean wrench plus only the torque (eval_shift/force: the force differs from
# training) or only the force (eval_shift/torque: the torque differs) of its training residual; and shows the
# clean policy the clean wrench less that residual (eval_shift/reverse: the compensated policy's shift on the
# clean sensor, in the clean policy) (shift_files.py).
set -euo pipefail
W=${1:?usage: run.sh WORK [STAGES]}
STAGES=${2:-all}
PY=${PYTHON:-python}
TRAIN_SETS=${TRAIN_SETS:-clean compensated uncompensated}
MAX_STEPS=${MAX_STEPS:-2000}
SEED=${TRAIN_SEED:-0}
SUFFIX=$([[ $SEED == 0 ]] || echo "_s$SEED")
export MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p "$W/logs"

# the reduced schedule's recording, training and evaluation settings (pipelines/tables.py SCHEDULES)
REC=(--task box_flip --episodes 40 --seed 0 --image-size 96x96 --jobs 1 --perturb 0.5 --perturb-kinds on_top)
# the uncompensated sensor: bias 2.0/-1.2/1.6 N and 0.05/-0.04/0.03 N m, a 0.4 kg tool with its centre of
# mass 2 cm, -1.5 cm, 3.5 cm from the sensor, the TCP 1 cm aside and 7 cm below the sensor
SENSOR=(--sensor-bias 2.0,-1.2,1.6,0.05,-0.04,0.03 --tool-mass 0.4 --sensor-com 0.02,-0.015,0.035
  --sensor-offset 0.01,0,0.07)
TRAIN=(--preset reduced --variant implicitrdp --max-steps "$MAX_STEPS" --batch-size 16 --seed "$SEED" --no-progress)
EVAL=(--task box_flip --trials 40 --seed-base 900000 --no-plots --no-progress --threads 1)

want() { [[ $STAGES == all || " $STAGES " == *" $1 "* ]]; }
run() { echo "+ $*" | tee -a "$W/logs/commands.txt" >&2; nice -n 10 "$@"; }
recorded() { [[ -f $1/summary.json ]]; }

if want record; then
  recorded "$W/demos/clean" || run $PY -m pipelines.sim.cli record "${REC[@]}" --out "$W/demos/clean" --overwrite
  recorded "$W/demos/biased" || run $PY -m pipelines.sim.cli record "${REC[@]}" "${SENSOR[@]}" --out "$W/demos/biased" --overwrite
  # the tare of the same sensor, taken once (the seed after the demonstrations': its own small offset)
  recorded "$W/demos/tare" || run $PY -m pipelines.sim.cli record --task box_flip --episodes 1 --seed 40 --tare \
    --image-size 96x96 "${SENSOR[@]}" --out "$W/demos/tare" --overwrite
fi
if want calibrate; then
  [[ -f $W/ft.yaml ]] || run $PY -m irdp_data.cli calibrate-ft "$W"/demos/tare/*.mcap --tcp-frame tcp --out "$W/ft.yaml" \
    > "$W/logs/calibrate.log" 2>&1
fi
if want ingest; then
  ingest() { [[ -d $W/data/$1.zarr ]] || run $PY -m irdp_data.cli ingest "$W"/demos/$2/box_flip_*.mcap \
    --out "$W/data/$1.zarr" --no-progress "${@:3}" > "$W/logs/ingest_$1.log" 2>&1; }
  ingest clean clean
  ingest compensated biased --ft-calibration "$W/ft.yaml" --tcp-frame tcp
  ingest uncompensated biased --tcp-frame tcp
fi
if [[ " $STAGES " == *" control "* && ! -d $W/data/truthcal.zarr ]]; then
  cat > "$W/ft_truth.yaml" <<YAML
ft_calibration: {bias: [2.0, -1.2, 1.6, 0.05, -0.04, 0.03], tool_mass_kg: 0.4, tool_com_m: [0.02, -0.015, 0.035]}
sensor_offset: [0.01, 0, 0.07]
YAML
  run $PY -m irdp_data.cli ingest "$W"/demos/biased/box_flip_*.mcap --out "$W/data/truthcal.zarr" --no-progress \
    --ft-calibration "$W/ft_truth.yaml" --tcp-frame tcp > "$W/logs/ingest_truthcal.log" 2>&1
  run $PY results/sensor/compare.py "$W/data/clean.zarr" "$W/data/truthcal.zarr" --out "$W/wrench_truthcal_vs_clean.json"
fi
if want compare; then
  run $PY results/sensor/compare.py "$W/data/clean.zarr" "$W/data/compensated.zarr" "$W/data/uncompensated.zarr" \
    --out "$W/wrench_vs_clean.json"
fi
if want check; then
  for d in clean compensated uncompensated; do
    # a failed check exits 1: its report is the result here
    run $PY -m irdp_data.cli check --json "$W/data/$d.zarr" > "$W/check_$d.json" || true
  done
fi
for d in $TRAIN_SETS; do
  r=$d$SUFFIX
  if want train && [[ ! -f $W/runs/$r/last/config.json ]]; then
    run $PY -m irdp_model.train --data "$W/data/$d.zarr" --out "$W/runs/$r" "${TRAIN[@]}" > "$W/logs/train_$r.log" 2>&1
  fi
  if want eval && [[ ! -f $W/eval/$r/results.json ]]; then
    run $PY -m pipelines.evaluate --checkpoint "$W/runs/$r/last" --data "$W/data/$d.zarr" --out "$W/eval/$r" \
      "${EVAL[@]}" > "$W/logs/eval_$r.log" 2>&1
  fi
  if want deployed && [[ ! -f $W/eval_deployed/$r/results.json ]]; then
    # the robot's live path corrects the sensor with the lab's calibration; a lab that never calibrated has none
    cal=(--ft-calibration "$W/ft.yaml")
    [[ $d == uncompensated ]] && cal=()
    run $PY -m pipelines.evaluate --checkpoint "$W/runs/$r/last" --data "$W/data/$d.zarr" --out "$W/eval_deployed/$r" \
      "${EVAL[@]}" "${SENSOR[@]}" "${cal[@]}" --tcp-frame tcp > "$W/logs/eval_deployed_$r.log" 2>&1
  fi
  if [[ " $STAGES " == *" shift "* && $d != uncompensated ]]; then
    [[ -f $W/ft_shift_reverse.yaml ]] || run $PY results/sensor/shift_files.py "$W" > "$W/logs/shift_files.log"
    parts=(force torque)
    [[ $d == clean ]] && parts=(reverse)
    for part in "${parts[@]}"; do
      [[ -f $W/eval_shift/$part$SUFFIX/results.json ]] || run $PY -m pipelines.evaluate --checkpoint "$W/runs/$r/last" \
        --data "$W/data/$d.zarr" --out "$W/eval_shift/$part$SUFFIX" "${EVAL[@]}" "${SENSOR[@]}" \
        --ft-calibration "$W/ft_shift_$part.yaml" > "$W/logs/eval_shift_$part$SUFFIX.log" 2>&1
    done
  fi
done
if want report; then
  run $PY results/sensor/report.py "$W" --out results/sensor/results.json
fi
