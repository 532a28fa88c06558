#!/usr/bin/env bash
# The main job on the built-in synthetic world: install, build, generate the ID and OOD
# synthetic datasets, write a video of the world and ingest it like real footage (with its
# action sidecar), train the smoke config on 1 + 2 ranks, evaluate the trained model on held-out
# episodes (the paper's tables, pictures), and export its latent actions.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
./scripts/build.sh
# OpenMP threads sleep while they wait: several processes share these cores (README "Threads").
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY-PASSIVE}
gdlam=build/bin/gdlam
config=configs/smoke.pbtxt

echo "demo: generating the synthetic tabletop world (ID split, plus a video of its first episodes)"
mkdir -p data/demo-video
$gdlam synth --config $config --out data/synth --video data/demo-video/tabletop.mp4
echo "demo: generating the out-of-distribution split (new textures, colours, layout; same causes)"
$gdlam synth --config $config --out data/synth-ood --split ood
echo "demo: ingesting the video as if it were real footage"
$gdlam ingest --config $config --out data/mine data/demo-video/tabletop.mp4

for d in data/synth data/synth-ood data/mine; do
  echo
  $gdlam inspect $d
done

echo
echo "demo: training the smoke config on 1 coordinator + 2 workers (runs/demo, fresh each time)"
rm -rf runs/demo
WORKERS=2 ./scripts/launch.sh --config $config --run-dir runs/demo --log-level warn
$gdlam inspect runs/demo
echo "demo: loss curve (runs/demo/metrics.jsonl; TensorBoard: tensorboard --logdir runs/demo)"
awk -F'"loss/total": ' '{ split($2, a, ","); split($1, s, "\"step\": "); split(s[2], t, ",");
  loss[NR] = a[1]; step[NR] = t[1] }
  END { for (i = 1; i <= NR; i += (NR > 8 ? int(NR / 8) : 1)) printf "  step %3d  loss %.4f\n", step[i], loss[i];
        printf "  step %3d  loss %.4f\n", step[NR], loss[NR] }' runs/demo/metrics.jsonl

echo
echo "demo: held-out episodes for evaluation (same world, another seed: never seen in training)"
$gdlam synth --config $config --out data/synth-heldout --set synth.seed=2 --set synth.num_episodes=24 --log-level warn
echo "demo: evaluating runs/demo on them (report, tables and pictures in runs/demo/eval)"
$gdlam eval --checkpoint runs/demo --data data/synth-heldout --ood data/synth-ood --out runs/demo/eval \
  --config $config --log-level warn
echo
echo "demo: exporting the latent actions of the ingested video for downstream pretraining"
$gdlam encode --checkpoint runs/demo/latest --data data/mine --out runs/demo/latents.h5 --log-level warn
