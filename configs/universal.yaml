# Shipped model "universal": one model for any rig (docs/MODEL_ZOO.md). Every optimizer step
# draws a new random rig (3-12 cameras on a ring around the space, random distances, heights,
# look-at points, roll, fields of view, image sizes and radial distortion) and a random capture
# space (4.8-12 m per side) at the Shelf voxel spacing (101.3 mm x 101.3 mm x 105.3 mm); COCO-17
# people from the CMU mocap prior (trial 131_03 held out). Starts from the shipped shelf weights
# (same networks). Validation: held-out scenes on the Shelf rig, which training never sees.
#   fastervoxelpose train --config configs/universal.yaml
# This is the first run of the shipped model (800 steps); scripts/universal_study.sh continues it
# by 2,400 and 3,200 steps, then twice by 6,400 (seeds 3 and 4), averages those two, and continues
# the mean by 6,400 steps with the detector's coverage input (--set
# model.overrides.coverage_input=true): those are the shipped weights (docs/MODEL_ZOO.md, "universal").
name: universal
seed: 0
model:
  preset: shelf
  overrides: {cube_voxels: 32}
  init: shelf
data:
  source: synthetic
  rig: builtin:shelf
  random_rigs: {}
  poses: mocap
  mocap: ../../shared/data/mocap_cmu
  holdout_trials: ["131_03"]
  max_people: 10
  heatmap_sigma: 3.0
  detector_noise: true
optim:
  lr: 5.0e-4
  schedule: cosine
  warmup_steps: 20
  ground_truth_proposal_steps: 0
run:
  steps: 800
  batch_size: 2
  device: auto
  precision: auto
  threads: 1
  checkpoint_every: 25
  keep_checkpoints: 2
  log_every: 5
  val_every: 200
  val_scenes: 8
  output_dir: ../out/train/universal
  time_limit_s: 5100
