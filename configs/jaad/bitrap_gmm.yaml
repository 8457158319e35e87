# BiTraP-GMM on JAAD boxes (Table I): 4-d outputs as two independent bivariate blocks (centre, size).
#   bitrap train configs/jaad/bitrap_gmm.yaml --out runs/jaad_gmm
#   bitrap eval runs/jaad_gmm --split test --samples 20
# 15 observed + 45 predicted frames at 30 Hz; boxes as centre/size / image size; no rotation.
data:
  source: jaad
  t_obs: 15
  t_fut: 45
  min_history: 15
  rotate: false
  # Unlike the other JAAD configs, the GMM also sees each observed box's velocity (8-d input): with the
  # boxes alone (4-d) its most-likely path stayed near zero motion whatever the past (validation box ADE
  # ~50 px for 5 epochs against 21 px for BiTraP-NP); the likelihood loss gives the encoder a weaker
  # push to find the motion than the NP's best-of-20 L2 does.
  box_features: box_velocity
model:
  variant: bitrap_gmm
  components: 25
  input_dim: 8
  output_dim: 4
  hidden: 256
  mlp: [128, 64]
  future_hidden: 32
  decoder_input: 256
  dropout: 0.25
  # The mixture works in units of 0.01 image fractions (19 px across, 11 px down), where velocities
  # are O(1) as metres are on ETH-UCY; in image fractions (1.0) the sigmas start ~400 px wide and the
  # means barely learn (the first run's most-likely path ignored the observed boxes).
  output_unit: 0.01
  # In those units: every velocity sigma >= 0.5 unit/s (0.3 px per frame) and every goal sigma >= 0.5
  # unit (10 px across); the default floor (-7) let the velocity sigmas collapse to ~0.06 px per step.
  log_sigma_min: -0.7
  # The official clamp of the goal log-likelihood (6) sits below what the floor allows; 30 is above it.
  goal_log_prob_max: 30.0
optim:
  lr: 1.0e-3
  lr_decay: 0.999
  batch_size: 128
  epochs: 12
  grad_clip: 1.0
  kl_floor: 0.07
run:
  seed: 0
  precision: fp32
  eval_samples: 20
  select_metric: ade       # best-of-20 mean L2 over the 4 box coordinates (pixels), on validation
