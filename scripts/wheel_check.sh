#!/usr/bin/env bash
# The released package, not the checkout: build the sdist and the wheel (python -m build), check their metadata
# (twine check), install the wheel with its [vizdoom,zoo] extras into a fresh virtualenv outside the repository and,
# from folders outside the repository, train a short BPPO run with the packaged hyperparameters, play it (enjoy) and
# report on it. Fails (non-zero exit, the step named) at the first thing that does not hold.
#
#   bash scripts/wheel_check.sh            (make wheel-check)
#   PYTHON=/path/to/python bash scripts/wheel_check.sh     the Python that builds (default: .venv/bin/python)
#
# Needs the `build` and `twine` packages of the test extra in that Python. Every file it writes lies in one temporary
# folder, removed on exit.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
PY="${PYTHON:-$REPO/.venv/bin/python}"
ENV_ID="sb3_branching/HybridTarget-v0"
RUN_NAME="sb3_branching-HybridTarget-v0"
TORCH_SPEC="torch==2.13.0"  # the CPU build from the local index; any other spec pulls a multi-GB CUDA build

WORK="$(mktemp -d "${TMPDIR:-/tmp}/sb3_branching_wheel_check.XXXXXX")"
WORK="$(cd "$WORK" && pwd -P)"
trap 'rm -rf "$WORK"' EXIT
trap 'exit 130' INT TERM  # through the EXIT trap
# a stalled connection to the package index is retried after 30 s (pip's 5 retries), not after 180
export PIP_DEFAULT_TIMEOUT="${WHEEL_CHECK_PIP_TIMEOUT:-30}"

step() { echo "== wheel-check [${SECONDS}s]: $*"; }
fail() {
    echo "wheel-check FAILED: $*" >&2
    exit 1
}
need_file() { [ -s "$1" ] || fail "$2: expected file $1 is missing or empty"; }

case "$WORK/" in
"$REPO"/*) fail "the temporary folder $WORK lies inside the repository $REPO (set TMPDIR elsewhere)" ;;
esac
[ -x "$PY" ] || fail "no Python at $PY (run make install, or set PYTHON)"
VERSION="$(tr -d '[:space:]' <"$REPO/sb3_branching/version.txt")"

step "build sdist and wheel of $REPO (version $VERSION)"
"$PY" -m build --outdir "$WORK/dist" "$REPO" >"$WORK/build.log" 2>&1 || {
    tail -n 30 "$WORK/build.log" >&2
    fail "python -m build"
}
WHEEL="$WORK/dist/sb3_branching-$VERSION-py3-none-any.whl"
SDIST="$WORK/dist/sb3_branching-$VERSION.tar.gz"
need_file "$WHEEL" "python -m build (wheel named after version.txt)"
need_file "$SDIST" "python -m build (sdist named after version.txt)"

step "twine check"
"$PY" -m twine check --strict "$WORK"/dist/*

step "the package data is in both archives"
"$PY" - "$WHEEL" "$SDIST" "$REPO" <<'PYEOF'
import glob, os, sys, tarfile, zipfile

wheel, sdist, repo = sys.argv[1:]
data = sorted(os.path.relpath(p, repo) for p in glob.glob(os.path.join(repo, "sb3_branching", "hyperparams", "*.yml")))
data += ["sb3_branching/version.txt", "sb3_branching/py.typed"]
in_wheel = set(zipfile.ZipFile(wheel).namelist())
with tarfile.open(sdist) as tar:
    in_sdist = {name.split("/", 1)[1] for name in tar.getnames() if "/" in name}
missing = [f"{path} (wheel)" for path in data if path not in in_wheel]
missing += [f"{path} (sdist)" for path in data + ["CHANGELOG.md"] if path not in in_sdist]
if missing:
    sys.exit("missing from the archives: " + ", ".join(missing))
print(f"{len(data)} data files in both")
PYEOF

step "fresh virtualenv in $WORK/venv: $TORCH_SPEC, then the wheel with [vizdoom,zoo]"
"$PY" -m venv "$WORK/venv"
VPY="$WORK/venv/bin/python"
# --no-compile: no byte-compiling of torch's and the dependencies' sources (slow; the check imports few of them)
"$VPY" -m pip install -q --no-compile "$TORCH_SPEC"
"$VPY" -m pip install -q --no-compile "$WHEEL[vizdoom,zoo]"

# nothing of the checkout may leak in: no PYTHONPATH, and every command runs outside the repository
unset PYTHONPATH
mkdir -p "$WORK/train_cwd" "$WORK/other_cwd"
LOGS="$WORK/train_cwd/logs"

step "the installed package is the venv's, not the checkout's"
cd "$WORK/other_cwd"
"$VPY" - "$REPO" "$WORK/venv" "$VERSION" <<'PYEOF'
import os, sys

import sb3_branching
from sb3_branching.zoo.registry import default_hyperparams_file

repo, venv, version = sys.argv[1:]
where = os.path.realpath(sb3_branching.__file__)
print(f"sb3_branching {sb3_branching.__version__} from {where}")
if where.startswith(repo + os.sep) or not where.startswith(os.path.realpath(venv) + os.sep):
    sys.exit(f"sb3_branching is imported from {where}, not from the virtualenv {venv}")
if sb3_branching.__version__ != version:
    sys.exit(f"sb3_branching.__version__ is {sb3_branching.__version__!r}, version.txt says {version!r}")
for algo in ("bppo", "bdq", "ppo", "a2c"):
    path = default_hyperparams_file(algo)
    if path is None or not os.path.realpath(path).startswith(os.path.dirname(where) + os.sep):
        sys.exit(f"default hyperparameter file of {algo}: {path}, expected one inside {os.path.dirname(where)}")
PYEOF

step "train (from $WORK/train_cwd, packaged hyperparameters)"
cd "$WORK/train_cwd"
"$VPY" -m sb3_branching train --algo bppo --env "$ENV_ID" -n 512 --seed 1 --eval-freq -1 -f logs \
    -params n_steps:64 batch_size:32 n_epochs:1 --verbose 0 || fail "train exited with status $?"
RUN="$LOGS/bppo/${RUN_NAME}_1"
need_file "$RUN/$RUN_NAME.zip" "train"
need_file "$RUN/$RUN_NAME/config.yml" "train"
need_file "$RUN/$RUN_NAME/args.yml" "train"
"$VPY" - "$RUN/$RUN_NAME/args.yml" "$WORK/venv" <<'PYEOF'
import os, sys

import yaml

args_file, venv = sys.argv[1:]
with open(args_file) as fh:
    conf = yaml.unsafe_load(fh)["conf_file"]  # rl-zoo3 dumps an OrderedDict
if not conf or not os.path.realpath(conf).startswith(os.path.realpath(venv) + os.sep):
    sys.exit(f"{args_file}: train used the hyperparameter file {conf!r}, not the one packaged in {venv}")
print(f"hyperparameters from {conf}")
PYEOF

step "enjoy (from $WORK/other_cwd)"
cd "$WORK/other_cwd"
"$VPY" -m sb3_branching enjoy --algo bppo --env "$ENV_ID" -f "$LOGS" --episodes 2 -n 400 --verbose 0 ||
    fail "enjoy exited with status $?"
ls "$RUN"/tests/HybridTarget-v0/*.monitor.csv >/dev/null 2>&1 || fail "enjoy: no test episode log in $RUN/tests/HybridTarget-v0"

step "report (from $WORK/other_cwd)"
"$VPY" -m sb3_branching report "$LOGS" --out "$WORK/other_cwd/report" --smooth 5 || fail "report exited with status $?"
need_file "$WORK/other_cwd/report/summary.md" "report"
need_file "$WORK/other_cwd/report/training_$RUN_NAME.png" "report"
need_file "$WORK/other_cwd/report/test_$RUN_NAME.png" "report"
grep -q "| BPPO |" "$WORK/other_cwd/report/summary.md" || fail "report: summary.md has no BPPO row"

step "ViZDoom task from the wheel (a few steps)"
"$VPY" - <<'PYEOF'
import gymnasium as gym

import sb3_branching

env = sb3_branching.HybridActionWrapper(gym.make("sb3_branching/DoomNavigateDense-v0"))
env.reset(seed=0)
for _ in range(8):
    env.step(env.action_space.sample())
env.close()
PYEOF

step "passed: wheel and sdist of sb3-branching $VERSION build, pass twine check, and train/enjoy/report from a clean venv"
