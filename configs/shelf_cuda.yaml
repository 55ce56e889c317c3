# GPU training of the Shelf model: one CUDA GPU, under 10 minutes (run.time_limit_s), the
# reference architecture (64^3 person cubes), batch 8, 8 data-loading workers, bf16 autocast.
#   fastervoxelpose train --config configs/shelf_cuda.yaml
# Untested on a GPU in this project so far (no GPU was available); tested on CPU for a few steps
# (tests/test_training.py::test_cuda_config_runs_a_few_steps_on_cpu).
name: shelf_cuda
seed: 0
model:
  preset: shelf
  overrides: {cube_voxels: 64}
data:
  source: synthetic
  rig: builtin:shelf
  poses: mocap
  mocap: ../../shared/data/mocap_cmu
  holdout_trials: ["131_03"]
  max_people: 10
  heatmap_sigma: 3.0
  detector_noise: true
  workers: 8
optim:
  lr: 5.0e-4
  schedule: cosine
  warmup_steps: 200
  ground_truth_proposal_steps: 1000
run:
  steps: 6000
  batch_size: 8
  device: cuda
  precision: auto
  checkpoint_every: 500
  log_every: 50
  val_every: 1000
  val_scenes: 64
  output_dir: ../out/train/shelf_cuda
  time_limit_s: 570
