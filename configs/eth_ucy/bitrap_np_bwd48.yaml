# BiTraP-NP at the paper's width (hidden 256) except for the backward decoder GRU, 48 wide with
# 48-wide inputs, trained on a twice-longer schedule (learning rate decayed 0.9995 per step
# instead of 0.999, 24 epochs and at least 6000 steps instead of 12 and 3000: the rate ends near
# the same 3e-5). The backward rollout is the only part that runs once per sample, so its width
# sets the cost of many-sample prediction (docs/benchmarks.md, benchmarks/backward_width.txt).
# It was trained to meet both the accuracy and the latency targets of the foundation issue: it
# meets the latency (one agent, 2000 samples, about 13-15 ms) and misses the accuracy by
# 0.002 / 0.019 m (five-scene honest average 0.272 / 0.509; docs/results.md).
#   bitrap reproduce eth_ucy --model bitrap_np_bwd48 --protocol honest
# Only what differs from the dataclass defaults (bitrap/config.py) would need to be here; the
# settings that define the paper's model are repeated for the reader.
data:
  source: eth_ucy
  scene: eth
  protocol: honest        # honest | legacy (the Trajectron++ leak, for reproducing published numbers only)
  min_history: 2          # training windows with >= 2 observed steps; val/test need all 8
  rotate: true            # one of 24 rotations per training window
model:
  variant: bitrap_np
  hidden: 256
  latent: 32
  mlp: [128, 64]
  future_hidden: 32
  decoder_input: 256
  backward_hidden: 48
  backward_input: 48
  dropout: 0.25
  k_train: 20
  best_of_many: goal
optim:
  lr: 1.0e-3
  lr_decay: 0.9995        # per iteration; half the official decay rate, over twice the steps
  batch_size: 128
  # bitrap_np's 12 epochs / 3000 steps at decay 0.999 leave validation ADE still falling by a few
  # mm per epoch at the end (metrics.jsonl of the reproduce runs); this spreads the same decay
  # over twice the steps. univ (109 steps per epoch) gets 56 epochs from min_steps.
  epochs: 24
  min_steps: 6000
  grad_clip: 1.0
  kl_max: 100.0
  kl_center: 400
  kl_width: 100.0
  kl_floor: 0.001
run:
  seed: 0
  precision: fp32        # bf16 autocast is ~10% faster here with the same validation ADE (docs/results.md)
  eval_samples: 20
  select_metric: ade
