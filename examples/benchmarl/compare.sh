#!/usr/bin/env bash
# BenchMARL against fleetbench at equal env steps on navigation-n4 (docs/plugins.md, section 5).
# Run from the repository root after setup_venv.sh; about 40 min of one core here. Then:
#   .venv-benchmarl/bin/python -m fleetbench_benchmarl.compare runs/benchmarl-compare
set -euo pipefail
R=${1:-runs/benchmarl-compare}
mkdir -p "$R"
for s in 0 1 2; do
  fleetbench train --algo mappo --scenario navigation-n4 --seed $s --steps 32000 --out $R/fleetbench-mappo-s$s \
      --set train.torch_threads=1 > $R/fleetbench-mappo-s$s.log 2>&1
  .venv-benchmarl/bin/python -m fleetbench_benchmarl.run --algorithm mappo --task navigation-n4 --frames 32000 \
      --seed $s --threads 1 --out $R/benchmarl-mappo-s$s > $R/benchmarl-mappo-s$s.log 2>&1
  .venv-benchmarl/bin/python -m fleetbench_benchmarl.run --algorithm mappo --task navigation-n4 --frames 32000 \
      --seed $s --threads 1 --lr 0.0005 --out $R/benchmarl-mappo-lr5e-4-s$s > $R/benchmarl-mappo-lr5e-4-s$s.log 2>&1
done
.venv-benchmarl/bin/python -m fleetbench_benchmarl.run --algorithm qmix --task navigation-n4 --frames 32000 \
    --seed 0 --threads 1 --out $R/benchmarl-qmix-s0 > $R/benchmarl-qmix-s0.log 2>&1
