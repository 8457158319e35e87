# BiTraP-GMM on PIE boxes (Table I): 4-d outputs as two independent bivariate blocks (centre, size).
#   bitrap train configs/pie/bitrap_gmm.yaml --out runs/pie_gmm
#   bitrap eval runs/pie_gmm --split test --samples 20
# 15 observed + 45 predicted frames at 30 Hz; boxes as centre/size / image size; no rotation.
data:
  source: pie
  t_obs: 15
  t_fut: 45
  min_history: 15
  rotate: false
model:
  variant: bitrap_gmm
  components: 25
  input_dim: 4
  output_dim: 4
  hidden: 256
  mlp: [128, 64]
  future_hidden: 32
  decoder_input: 256
  dropout: 0.25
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
