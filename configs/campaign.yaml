# The long run (docs/MODEL_ZOO.md, "The campaign"): the default models trained in stages of
# warm-restart cosine continuations until their validation curves flatten. Resumable: run the
# same command again and it continues from the newest checkpoint (or, on another machine, from
# the committed state in campaign/).
#   fastervoxelpose campaign --config configs/campaign.yaml --time-limit 2h
#   fastervoxelpose campaign --config configs/campaign.yaml --status
output_dir: ../out/train/campaign
state_dir: ../campaign
# patience 3: the validation rows are 8 scenes; on them shelf's stages 4-5 and campus's stage 4 looked
# flat (patience 2 stopped them), while the 100-scene test protocol found each better than the last
# (docs/MODEL_ZOO.md, "The campaign's third run")
plateau: {metric: mpjpe@500, patience: 3, min_delta: 0.02, max_stages: 100}
models:
  # universal: from the shipped weights (25,600 random-rig steps), lr 1e-4: it is far along
  universal:
    config: universal.yaml
    init: universal
    stage_steps: 800
    seed: 6
    overrides: {model.overrides.coverage_input: true, optim.lr: 1.0e-4, run.val_every: 200,
                run.checkpoint_every: 25, run.threads: 1, run.progress: "off"}
  # the rig models: from their shipped weights (400-966 steps), lr 2.5e-4, matched proposals only,
  # the joint network on 2 people of each scene (the cheaper step, docs/MODEL_ZOO.md)
  shelf:
    config: shelf.yaml
    init: shelf
    stage_steps: 800
    seed: 11
    overrides: {optim.lr: 2.5e-4, optim.ground_truth_proposal_steps: 0, optim.joint_people: 2, run.val_every: 400,
                run.checkpoint_every: 25, run.threads: 1, run.progress: "off"}
  campus:
    config: campus.yaml
    init: campus
    stage_steps: 800
    seed: 11
    overrides: {optim.lr: 2.5e-4, optim.ground_truth_proposal_steps: 0, optim.joint_people: 2, run.val_every: 400,
                run.checkpoint_every: 25, run.threads: 1, run.progress: "off"}
  panoptic:
    config: panoptic.yaml
    init: panoptic
    stage_steps: 800
    seed: 11
    overrides: {optim.lr: 2.5e-4, optim.ground_truth_proposal_steps: 0, optim.joint_people: 2, run.val_every: 400,
                run.checkpoint_every: 25, run.threads: 1, run.progress: "off"}
  # the CPU-sized family (docs/MODEL_ZOO.md, "A network sized for the CPU"): every network at half
  # width (bird's-eye 16, plane 16, weight 16), warm-started from the shipped universal weights cut
  # down to those widths (training.loop: model.init of a wider model); lr 4e-4 (the cut networks
  # start far from a minimum: 284 mm MPJPE@500 at step 0). Run it beside the others:
  #   fastervoxelpose campaign --config configs/campaign.yaml --model universal_cpu
  # Stages 1-8 at lr 4e-4; from stage 9 lr 2e-4 (stages 6-8 stopped gaining on MPJPE@500); from
  # stage 10 the joint network on 2 people of each scene, as the rig models (the cheaper step:
  # 2.25x the samples per CPU second, docs/MODEL_ZOO.md "A cheaper training step"; stage 10 took
  # 0.81 s a step against 1.18 for stage 9 and ended at the best joint L1 yet, 23.0 mm). Its flat
  # rule reads the validation joint L1, which fell 24.1 -> 23.3 mm over stages 5-8 while the
  # 8-scene MPJPE@500 moved 53.6 -> 60.5 -> 57.8 -> 56.2 with detector and proposal noise; a 1 %
  # gain over three stages counts (0.2-0.5 mm a stage now, the rows' noise ~0.3 mm).
  universal_cpu:
    config: universal.yaml
    init: universal
    stage_steps: 800
    seed: 31
    plateau: {metric: val_joint_l1_mm, min_delta: 0.01}
    overrides: {model.overrides.coverage_input: true, model.overrides.detector_width: 16,
                model.overrides.joint_width: 16, model.overrides.weight_width: 16, optim.lr: 2.0e-4,
                optim.joint_people: 2, run.val_every: 200, run.checkpoint_every: 25, run.threads: 1, run.progress: "off"}
  # The reference's 64^3 person cubes (31 mm voxels against 62.5 mm at 32^3), warm-started from the
  # 32^3 `universal` (every network is convolutional, so the weights carry over; the plane network
  # sees each person at twice the scale). A probe of 10 steps: validation joint L1 55.4 -> 37.2 mm
  # (the parent at 32^3: ~21 mm), 1.8 s a step on one AMD EPYC core with the joint network on 2
  # people of each scene. Stages 1-2 trained the detector too, and it lost 2 points of recall on
  # the test scenes (docs/MODEL_ZOO.md, "64^3 cubes from the 32^3 weights"); from stage 3 the
  # detector is universal's, kept as it is (model.detector_init, optim.train_detector: false). Flat by
  # the rule after stage 5 (validation joint L1 21.1-21.7 mm, its parent's level).
  universal64:
    config: universal.yaml
    init: universal
    stage_steps: 800
    seed: 41
    plateau: {metric: val_joint_l1_mm, min_delta: 0.01}
    overrides: {model.overrides.coverage_input: true, model.overrides.cube_voxels: 64, optim.lr: 2.5e-4,
                optim.joint_people: 2, model.detector_init: universal, optim.train_detector: false,
                run.val_every: 400, run.checkpoint_every: 25, run.threads: 1, run.progress: "off"}
  # universal64 continued with a changed recipe (eighth session): 4 people of each scene through the
  # joint network (twice the joint-network samples a step) at lr 1e-4, from universal64's flat state.
  # The question: is the 64^3 joint network's gap with detector noise a matter of samples?
  universal64_p4:
    config: universal.yaml
    init: ../campaign/universal64.safetensors
    stage_steps: 800
    seed: 51
    plateau: {metric: val_joint_l1_mm, min_delta: 0.01}
    overrides: {model.overrides.coverage_input: true, model.overrides.cube_voxels: 64, optim.lr: 1.0e-4,
                optim.joint_people: 4, model.detector_init: universal, optim.train_detector: false,
                run.val_every: 400, run.checkpoint_every: 25, run.threads: 1, run.progress: "off"}
  # universal64_p4's recipe on the shipped 32^3 `universal` (ninth session, 2026-12-25): 4 people of
  # each scene through the joint network at lr 1e-4, the detector kept as it is. At 64^3 the recipe
  # took the validation joint L1 21.25 -> 20.82 mm in two stages and then went flat; the question is
  # whether the shipped default gains the same.
  universal_p4:
    config: universal.yaml
    init: universal
    stage_steps: 800
    seed: 61
    plateau: {metric: val_joint_l1_mm, min_delta: 0.01}
    overrides: {model.overrides.coverage_input: true, optim.lr: 1.0e-4, optim.joint_people: 4,
                model.detector_init: universal, optim.train_detector: false,
                run.val_every: 400, run.checkpoint_every: 25, run.threads: 1, run.progress: "off"}
