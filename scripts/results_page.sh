#!/usr/bin/env bash
# Regenerates docs/results/README.md from the evaluation folders copied into docs/results/.
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/python -m mesh_mcl_ros.evaluation.results_page \
    --run hall=docs/results/hall --run apartment=docs/results/apartment \
    --run "apartment (heavy as-built)=docs/results/apartment_heavy" \
    --run fzk_haus=docs/results/fzk_haus \
    --run stairwell=docs/results/stairwell \
    --add stairwell=docs/results/stairwell_plain \
    --add stairwell=docs/results/stairwell_diffusion \
    --run site=docs/results/site \
    --run "site (heavy as-built)=docs/results/site_heavy" \
    --run "site, storey hedge off=docs/results/site_no_hedge" \
    --run "site, before the size rule=docs/results/site_fixed_steps" \
    --run "site (heavy as-built), before the size rule=docs/results/site_heavy_fixed_steps" \
    --run "stairwell, storey hedge on=docs/results/stairwell_hedge" \
    --run "stairwell (identical storeys, cf7e114)=docs/results/stairwell_identical_storeys" \
    --run "stairwell (identical storeys, cf7e114), separate heads=docs/results/stairwell_separate" \
    --train "hall, decoder_conf=docs/training/hall/train_log.csv" \
    --train "apartment, decoder_conf (shipped)=docs/training/apartment/train_log.csv" \
    --train "apartment, diffusion (ablation)=docs/training/apartment_diffusion/train_log.csv" \
    --train "apartment, plain decoder (ablation)=docs/training/apartment_plain/train_log.csv" \
    --train "FZK-Haus (IFC), decoder_conf=docs/training/fzk_haus/train_log.csv" \
    --train "stairwell, decoder_conf=docs/training/stairwell/train_log.csv" \
    --train "stairwell, diffusion (ablation)=docs/training/stairwell_diffusion/train_log.csv" \
    --train "stairwell, plain decoder (ablation)=docs/training/stairwell_plain/train_log.csv" \
    --train "site, decoder_conf=docs/training/site/train_log.csv" \
    --train "site, decoder_conf, before the size rule=docs/training/site_fixed_steps/train_log.csv" \
    --train "stairwell (identical storeys), decoder_conf=docs/training/stairwell_identical_storeys/train_log.csv" \
    --train "stairwell (identical storeys), decoder_conf, separate heads (ablation)=docs/training/stairwell_separate/train_log.csv" \
    --link "hall=![recall curves](hall/recall_curves.png) ![beta](hall/beta_error_decoder_conf.png) ![particles](hall/particles_storey0.png)" \
    --link "apartment=The confidence decoder is the shipped model; the paper's ablation -- the decoder without the gate and the diffusion head -- was trained with the same recipe, see [docs/training/apartment_plain](../training/apartment_plain/) and [docs/training/apartment_diffusion](../training/apartment_diffusion/). The gate takes MCL Continuous Recall@1 m from 0.79 to 0.92 with the paper's filter (paper: 0.81 -> 0.86) and place recognition from 0.32 to 0.48 (paper: 0.60 -> 0.71); part of it is our recipe's: without a gate nothing ranks the candidate headings of the run-time heading search, which is also why the diffusion head's place recognition is this low. ![recall curves](apartment/recall_curves.png) ![beta](apartment/beta_error_decoder_conf.png) ![particles](apartment/particles_storey1.png)" \
    --link "apartment (heavy as-built)=The shipped apartment model in the heavy as-built variant (more clutter, partitions removed or added, doors closed); no bar and no paper row for it. ![recall curves](apartment_heavy/recall_curves.png) ![particles](apartment_heavy/particles_storey1.png)" \
    --link "fzk_haus=The KIT FZK-Haus IFC model (AC20-FZK-Haus.ifc from ../shared/data, see its SOURCES.md; not in this repository): two storeys, 387 m^3, no paper counterpart; model trained with the same recipe, see [docs/training/fzk_haus](../training/fzk_haus/). ![recall curves](fzk_haus/recall_curves.png) ![beta](fzk_haus/beta_error_decoder_conf.png) ![particles](fzk_haus/particles_storey1.png)" \
    --link "stairwell (identical storeys, cf7e114)=The stairwell world as it was up to commit cf7e114, every floor with the same doors (scans on two storeys identical for the median pose); the world now cuts each floor's doors apart, the row above is the model retrained on it. Regenerate after \`git checkout cf7e114\`. ![recall curves](stairwell_identical_storeys/recall_curves.png) ![beta](stairwell_identical_storeys/beta_error_decoder_conf.png) ![particles](stairwell_identical_storeys/particles_storey1.png)" \
    --link "stairwell=Each floor's doors cut a few decimetres apart (median pose: 2-3 % of the rays differ between storeys, \`mesh-mcl inspect stairwell\`); the recipe unchanged, see [docs/training/stairwell](../training/stairwell/). The paper's ablation -- the plain decoder and the diffusion head, same recipe, [docs/training/stairwell_plain](../training/stairwell_plain/) and [docs/training/stairwell_diffusion](../training/stairwell_diffusion/) -- was evaluated in two more calls on the same queries (their own figures: plain decoder [recall curves](stairwell_plain/recall_curves.png), [particles](stairwell_plain/particles_storey1.png); diffusion [recall curves](stairwell_diffusion/recall_curves.png), [particles](stairwell_diffusion/particles_storey1.png)). The gate takes MCL Continuous Recall@1 m from 0.25 to 0.31 with the paper's filter (paper: 0.61 -> 0.73) and place recognition from 0.07 to 0.22 (paper: 0.52 -> 0.57); in map mode the plain decoder is ahead, 0.54 against 0.49, within what five walks tell apart (on evaluation seed 2: 0.60 against 0.70, [stairwell_seed2](stairwell_seed2/)). The diffusion head is last among the learned models, as in the paper (0.14 / 0.38; paper 0.51). ![recall curves](stairwell/recall_curves.png) ![beta](stairwell/beta_error_decoder_conf.png) ![particles](stairwell/particles_storey1.png)" \
    --link "stairwell (identical storeys, cf7e114), separate heads=![recall curves](stairwell_separate/recall_curves.png) ![particles](stairwell_separate/particles_storey1.png) -- the old world (regenerate after \`git checkout cf7e114\`), the shipped recipe with model.hypothesis_heads=separate, see [docs/training/stairwell_separate](../training/stairwell_separate/)" \
    --link "site=Three storeys, 9,102 m^3 (Aesch: 9,719); floors 1 and 2 from the same generator (1.7 % of rays apart, \`mesh-mcl inspect site\`). Trained with the building-size rule: 40 x 500 steps on 60,000 scans (twice the apartment's), see [docs/training/site](../training/site/); map mode with the storey hedge. Without the hedge map mode gives 0.75 (right storey 0.81; the row \"site, storey hedge off\"), so of 0.59 -> 0.91 the training gives 0.16 and the hedge 0.16; the hedge costs Reinit 0.52 -> 0.45. With the paper's filter Recall@1 m fell 0.33 -> 0.28 while Recall@2 m rose 0.41 -> 0.58. ![recall curves](site/recall_curves.png) ![beta](site/beta_error_decoder_conf.png) ![particles](site/particles_storey1.png)" \
    --link "site (heavy as-built)=The site model in the heavy as-built variant (more clutter, partitions removed or added, doors closed); no bar and no paper row for it. ![recall curves](site_heavy/recall_curves.png) ![particles](site_heavy/particles_storey1.png)" \
    --link "site, storey hedge off=The same model and queries as the site row, map mode without the storey hedge (\`--set filter.map_inject_storeys=0\`): what the hedge changes." \
    --link "site, before the size rule=The first site model: the same 10,000 steps and 30,000 scans as the 7x smaller apartment (validation Recall@1 m 0.08 and still rising, see [docs/training/site_fixed_steps](../training/site_fixed_steps/)); evaluated before the storey hedge. ![recall curves](site_fixed_steps/recall_curves.png) ![particles](site_fixed_steps/particles_storey1.png)" \
    --link "site (heavy as-built), before the size rule=The first site model in the heavy as-built variant. ![recall curves](site_heavy_fixed_steps/recall_curves.png)" \
    --link "stairwell, storey hedge on=The stairwell's plain decoder and diffusion head (the confidence decoder of the stairwell row was lost with a machine) on the same seed-1 queries, map mode with the storey hedge. Against the rows without the hedge (same queries), map-mode Continuous Recall@1 m: plain decoder 0.54 -> 0.35 (right storey 0.60 -> 0.41), diffusion 0.38 -> 0.61 (0.39 -> 0.65). One filter run each on five walks: no clear gain here; on evaluation seed 2, where the hedge was chosen (three filter seeds), the plain decoder went 0.58 -> 0.68. ![recall curves](stairwell_hedge/recall_curves.png) ![particles](stairwell_hedge/particles_storey1.png)" \
    --curves docs/results/training_curves.png \
    --out docs/results/README.md
