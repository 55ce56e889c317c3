# Shipped model "campus": Campus rig and capture space (reference §7.1), COCO-17 joints, trained on
# synthetic scenes (§11) with the CMU mocap pose prior (trial 131_03 held out) and synthetic
# detector noise. CPU budget config: 32^3 person cubes (the reference: 64^3), 1 thread.
#   fastervoxelpose train --config configs/campus.yaml
name: campus
seed: 0
model:
  preset: campus
  overrides: {cube_voxels: 32}
data:
  source: synthetic
  rig: builtin:campus
  poses: mocap
  mocap: ../../shared/data/mocap_cmu
  holdout_trials: ["131_03"]
  max_people: 5
  heatmap_sigma: 4.0
  detector_noise: true
optim:
  lr: 1.0e-3
  schedule: cosine
  warmup_steps: 20
  ground_truth_proposal_steps: 380
run:
  steps: 640
  batch_size: 2
  device: auto
  precision: auto
  threads: 1
  checkpoint_every: 25
  log_every: 5
  val_every: 320
  val_scenes: 8
  output_dir: ../out/train/campus
  time_limit_s: 450
