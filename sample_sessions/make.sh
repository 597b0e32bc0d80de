#!/usr/bin/env bash
# Regenerates the bundled sample sessions. Each line is the exact command that made one file.
set -euo pipefail
CCMMA=${CCMMA:-ccmma}
# A CCMMA with a slash (e.g. .venv/bin/ccmma) is relative to the caller's directory: make it
# absolute before changing into this folder. A bare name (ccmma) is looked up on PATH.
case $CCMMA in
  */*) CCMMA="$(cd "$(dirname "$CCMMA")" && pwd)/$(basename "$CCMMA")" ;;
esac
cd "$(dirname "$0")"
$CCMMA simulate --arm ccmma-4dof --errors paper --seed 1 --poses-per-hole 50 \
  --placement 700,-450,0,90 -o paper-table2.h5 --force
$CCMMA simulate --arm ccmma-4dof --errors paper --seed 2 --poses-per-hole 40 \
  --placement 700,-450,0,90 --placement 700,-450,-200,90,20 -o paper-two-placements.h5 --force
$CCMMA simulate --arm ccmma-4dof --errors paper --seed 3 --poses-per-hole 50 --outliers 0.01 \
  --placement 650,-450,100,90 -o paper-outliers.h5 --force
$CCMMA simulate --arm compact-4dof --errors random --seed 4 --poses-per-hole 40 --angle-unit deg \
  --placement 500,-400,0,90 --placement 550,-400,-100,90,20 -o compact-two-placements.h5 --force
$CCMMA simulate --arm aacmm-6axis --errors random --seed 5 --poses-per-hole 20 \
  --placement 700,-450,0,90 --placement 600,-400,-300,60,25 -o aacmm6-two-placements.h5 --force
$CCMMA simulate --arm aacmm-7axis --errors random --seed 6 --poses-per-hole 15 \
  --placement 700,-450,0,90 --placement 600,-400,-300,60,25 --placement -300,700,-100,0,-20 \
  -o aacmm7-three-placements.h5 --force
