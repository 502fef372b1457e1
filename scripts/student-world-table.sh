#!/usr/bin/env bash
# The student's-world table of docs/STUDENT.md: trains each named run into RUNS/NAME in turn
# (a stopped one goes on from its newest checkpoint), then measures the finished ones with
# `dppo compare --world` into RUNS/table, through the robot's camera.
#   scripts/student-world-table.sh RUNS THREADS [NAME...]
# A NAME is METHOD-sSEED: dppo, distill, rl-init, rl (the table), dppoA25 / dppoA75 (D-PPO at
# α/β = 0.25/0.75 and 0.75/0.25), dppoR (D-PPO from the robust teacher: the shipped student's
# run, measured against its own teacher, so not part of the table). Without names: the
# table's twelve runs and the two α/β runs on seed 1. DPPO=path picks the binary (default:
# target/release/dppo); DRY=1 prints the commands instead of running them.
set -euo pipefail
runs="${1:?usage: scripts/student-world-table.sh RUNS THREADS [NAME...]}"
threads="${2:?usage: scripts/student-world-table.sh RUNS THREADS [NAME...]}"
shift 2
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dppo="${DPPO:-$root/target/release/dppo}"
names=("$@")
if [[ ${#names[@]} == 0 ]]; then
  for s in 1 2 3; do names+=("dppo-s$s" "distill-s$s" "rl-init-s$s" "rl-s$s"); done
  names+=(dppoA25-s1 dppoA75-s1)
fi
run() { if [[ "${DRY:-0}" == 1 ]]; then echo "$@"; else "$@"; fi; }

table=()
for name in "${names[@]}"; do
  method="${name%-s*}"
  seed="${name##*-s}"
  [[ "$seed" =~ ^[0-9]+$ && "$seed" != "$name" ]] || { echo "error: $name is not METHOD-sSEED" >&2; exit 2; }
  extra=()
  case "$method" in
    dppo | distill | rl-init | rl) ;;
    dppoA25) method=dppo extra=(--set train.student.distill_weight=0.25 --set train.student.ppo_weight=0.75) ;;
    dppoA75) method=dppo extra=(--set train.student.distill_weight=0.75 --set train.student.ppo_weight=0.25) ;;
    dppoR) method=dppo extra=(--teacher teacher-robust) ;;
    *) echo "error: unknown method in $name (dppo, distill, rl-init, rl, dppoA25, dppoA75, dppoR)" >&2; exit 2 ;;
  esac
  run "$dppo" train --stage student --method "$method" --config "$root/configs/student_world.toml" \
    --seed "$seed" --threads "$threads" "${extra[@]}" --resume-or-start --out "$runs/$name"
  [[ "${name%-s*}" == dppoR ]] || table+=("$runs/$name")
done

# The table: every run against the nominal teacher, through the robot's camera (64 × 48 every
# 2nd step) rather than the training camera.
if [[ ${#table[@]} -gt 0 ]]; then
  run "$dppo" compare --world "${table[@]}" --threads "$threads" \
    --set env.perception.camera.width=64 --set env.perception.camera.height=48 \
    --set env.perception.camera.steps_per_frame=2 --out "$runs/table"
fi
