# Held-out synthetic scenes on the real Pose2Sim demo rig (4 portrait cameras, 1088x1920), for
# `fastervoxelpose eval --adapt` (docs/MODEL_ZOO.md, "universal"). No model is trained on it: the
# space (6 x 6 x 2 m) surrounds the point the four cameras look at; heatmaps are the images
# letterboxed into 800x608, 200x152 heatmaps (what `fastervoxelpose demo` does for this rig).
name: pose2sim_eval
seed: 0
model:
  preset: shelf
  overrides:
    cube_voxels: 32
    space: {size_mm: [6000.0, 6000.0, 2000.0], center_mm: [-900.0, 0.0, 800.0], voxels: [60, 60, 20]}
    heatmap_geometry: {letterbox: [[1088, 1920], [800, 608], [200, 152]]}
data:
  source: synthetic
  rig: ../../python/fastervoxelpose/data/demo/pose2sim/Calib_qualisys.toml
  poses: mocap
  mocap: ../../../shared/data/mocap_cmu
  holdout_trials: ["131_03"]
  max_people: 10
  heatmap_sigma: 3.0
  detector_noise: true
