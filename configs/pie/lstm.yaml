# LSTM encoder-decoder baseline on PIE boxes (the paper's Table I "LSTM"), split by set (train 01/02/04, val 05/06, test 03).
#   bitrap train configs/pie/lstm.yaml --out runs/pie_lstm
#   bitrap eval runs/pie_lstm --split test --samples 20
# 15 observed + 45 predicted frames at 30 Hz; boxes as centre/size / image size; no rotation.
data:
  source: pie
  t_obs: 15
  t_fut: 45
  min_history: 15
  rotate: false
model:
  variant: lstm
  input_dim: 4
  output_dim: 4
  hidden: 256
optim:
  lr: 1.0e-3
  lr_decay: 0.999
  batch_size: 128
  epochs: 12
  grad_clip: 1.0
run:
  seed: 0
  precision: fp32
  eval_samples: 20
  select_metric: ade       # best-of-20 mean L2 over the 4 box coordinates (pixels), on validation
