#!/usr/bin/env bash
cd /work/main
for level in heavy light; do
  echo "== $level"; date
  nice -n 15 .venv/bin/python docs/studies/beam_focus/filter_study.py apartment mesh_mcl_ros/assets/apartment.pt 2 "default;filter.map_short_weight=0.2" 3,4,5 $level 2>&1 | grep -v "Warn\|%|"
done
date
