# Control for the "universal" study (docs/MODEL_ZOO.md): the universal model's recipe (start from
# the shipped shelf weights, same networks, optimizer, schedule, seed and steps) on the Campus rig
# only, in the universal model's voxel spacing and the heatmap geometry that `eval --adapt` gives
# the universal model on configs/campus.yaml. scripts/universal_study.sh runs it (800 steps, then 2400 more).
name: matched_campus
seed: 0
model:
  preset: shelf
  overrides:
    cube_voxels: 32
    space: {size_mm: [12050.632911392406, 12050.632911392406, 2000.0], center_mm: [3000.0, 4500.0, 1000.0], voxels: [120, 120, 20]}
    heatmap_geometry: {letterbox: [[360, 288], [800, 640], [200, 160]]}
  init: shelf
data:
  source: synthetic
  rig: builtin:campus
  poses: mocap
  mocap: ../../../shared/data/mocap_cmu
  holdout_trials: ["131_03"]
  max_people: 5
  heatmap_sigma: 4.0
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
  val_every: 0
  val_scenes: 8
  output_dir: ../../out/train/matched_campus
