#!/usr/bin/env bash
# The main job on the built-in synthetic world: install, build, generate the ID and OOD
# synthetic datasets, ingest a video this script writes, and summarise the datasets.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
./scripts/build.sh
gdlam=build/bin/gdlam
config=configs/smoke.pbtxt

echo "demo: generating the synthetic tabletop world (ID and OOD splits)"
$gdlam synth --config $config --out data/synth
$gdlam synth --config $config --out data/synth-ood --split ood

echo "demo: writing a short video of the synthetic world and ingesting it"
mkdir -p data/demo-video
build/bin/bench_data --write-video data/demo-video/tabletop.mp4 --config $config
$gdlam ingest --config $config --out data/mine data/demo-video/tabletop.mp4

for d in data/synth data/synth-ood data/mine; do
  echo
  $gdlam inspect $d
done
