#!/usr/bin/env bash
# Regenerates docs/results/README.md from the evaluation folders copied into docs/results/.
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/python -m mesh_mcl_ros.evaluation.results_page \
    --run hall=docs/results/hall --run apartment=docs/results/apartment \
    --run stairwell=docs/results/stairwell \
    --run "stairwell (separate heads)=docs/results/stairwell_separate" \
    --train "hall, decoder_conf=docs/training/hall/train_log.csv" \
    --train "apartment, decoder_conf (shipped)=docs/training/apartment/train_log.csv" \
    --train "stairwell, decoder_conf=docs/training/stairwell/train_log.csv" \
    --train "stairwell, decoder_conf, separate heads (ablation)=docs/training/stairwell_separate/train_log.csv" \
    --link "hall=![recall curves](hall/recall_curves.png) ![beta](hall/beta_error_decoder_conf.png) ![particles](hall/particles_storey0.png)" \
    --link "apartment=![recall curves](apartment/recall_curves.png) ![beta](apartment/beta_error_decoder_conf.png) ![particles](apartment/particles_storey1.png)" \
    --link "stairwell=![recall curves](stairwell/recall_curves.png) ![beta](stairwell/beta_error_decoder_conf.png) ![particles](stairwell/particles_storey1.png)" \
    --link "stairwell (separate heads)=![recall curves](stairwell_separate/recall_curves.png) ![particles](stairwell_separate/particles_storey1.png) -- the shipped recipe with model.hypothesis_heads=separate, see [docs/training/stairwell_separate](../training/stairwell_separate/)" \
    --out docs/results/README.md
