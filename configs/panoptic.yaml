# Shipped model "panoptic": Panoptic HD cameras 00_03 00_06 00_12 00_13 00_23 (160906), Panoptic space, panoptic15, trained on
# synthetic scenes (§11) with the CMU mocap pose prior (trial 131_03 held out) and synthetic
# detector noise. CPU budget config: 32^3 person cubes (the reference: 64^3), 1 thread.
#   fastervoxelpose train --config configs/panoptic.yaml
name: panoptic
seed: 0
model:
  preset: panoptic
  overrides: {cube_voxels: 32}
data:
  source: synthetic
  rig: builtin:panoptic
  poses: mocap
  mocap: ../../shared/data/mocap_cmu
  holdout_trials: ["131_03"]
  max_people: 7
  heatmap_sigma: 3.0
  detector_noise: true
optim:
  lr: 1.0e-3
  schedule: cosine
  warmup_steps: 20
  ground_truth_proposal_steps: 240
run:
  steps: 400
  batch_size: 2
  device: auto
  precision: auto
  threads: 1
  checkpoint_every: 25
  log_every: 5
  val_every: 200
  val_scenes: 8
  output_dir: ../out/train/panoptic
  time_limit_s: 450
