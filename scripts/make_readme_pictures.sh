#!/usr/bin/env bash
# The README's two pictures, made with the project's own commands on a short BPPO run:
#   docs/_static/img/training_curve.png  python -m sb3_branching report: the run's training curve
#   docs/_static/img/doom_frames.png     python -m sb3_branching record-video --frame-strip: the trained agent playing
# Usage: scripts/make_readme_pictures.sh [STEPS]   (default 40000 env steps: 41 min on 2 CPU cores
# shared with other work, niced; the report and record-video steps take seconds of CPU each)
# Environment: PYTHON (default .venv/bin/python), OUT (default docs/_static/img), KEEP=1 keeps the temporary logs
# folder (its path is printed).
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-.venv/bin/python}
STEPS=${1:-40000}
if [ "$STEPS" -lt 8192 ]; then  # 8 envs, episodes of up to 525 steps: the curve needs a few finished ones per env
    echo "STEPS must be >= 8192, got $STEPS" >&2
    exit 2
fi
ENV_ID=sb3_branching/DoomNavigateDense-v0
OUT=${OUT:-docs/_static/img}
WORK=$(mktemp -d "${TMPDIR:-/tmp}/sb3_branching_pictures.XXXXXX")
if [ "${KEEP:-0}" = 1 ]; then echo "logs kept in $WORK"; else trap 'rm -rf "$WORK"' EXIT; fi

# 1. train (hyperparameters: the packaged bppo.yml entry of the env, 8 envs x 128 steps per rollout)
"$PYTHON" -m sb3_branching train --algo bppo --env "$ENV_ID" -n "$STEPS" --seed 0 --eval-freq -1 \
    --num-threads 1 -f "$WORK/logs" --verbose 0
# 2. the training curve (moving average over 20 episodes)
"$PYTHON" -m sb3_branching report "$WORK/logs" --out "$WORK/report" --smooth 20
# 3. 200 steps of the trained agent: an mp4 and 5 of its frames (steps 0, 50, ..., 200) in one row at the game's
#    160x120 (5 x 160 + 4 x 2 = 808 pixels: not downscaled). --stochastic samples the actions: the mean action of a
#    40k-step agent mostly stands facing a wall, the sampled one walks the maze.
"$PYTHON" -m sb3_branching record-video --algo bppo --env "$ENV_ID" -f "$WORK/logs" -n 200 --seed 0 --stochastic \
    -o "$WORK/videos" --frame-strip "$WORK/doom_frames.png" --frames 5 --strip-width 808 --verbose 0

mkdir -p "$OUT"
cp "$WORK/report/training_sb3_branching-DoomNavigateDense-v0.png" "$OUT/training_curve.png"
cp "$WORK/doom_frames.png" "$OUT/doom_frames.png"
ls -l "$OUT/training_curve.png" "$OUT/doom_frames.png"
