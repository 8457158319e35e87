# BiTraP-NP with a 32-wide backward decoder (as bitrap_np_bwd32.yaml) whose input at every step also
# gets a linear map of the forward decoder's 256-wide state at that step (model.backward_context).
# The map runs once per agent, so many-sample latency stays that of bitrap_np_bwd32; the narrow
# backward GRU is fed the agent context along the whole rollout instead of only through its first
# state. Not in the paper; an attempt to win back the accuracy the narrow decoder costs at the same
# latency (docs/results.md, "A narrow backward decoder"). Seed 0 (AMD EPYC): five-scene honest
# average 0.275 / 0.508 m, against 0.277 / 0.513 without the context; the 48-wide version
# (bitrap_np_bwd48_ctx.yaml) is the one that reaches 0.27 / 0.49.
#   bitrap reproduce eth_ucy --model bitrap_np_bwd32_ctx --protocol honest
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
  backward_hidden: 32
  backward_input: 32
  backward_context: true
  dropout: 0.25
  k_train: 20
  best_of_many: goal
optim:
  lr: 1.0e-3
  lr_decay: 0.999         # per iteration
  batch_size: 128
  # The official 50 epochs are not needed: with lr decaying 0.999 per step the rate is 3e-5
  # after ~3500 steps (12 epochs of ~290 steps) and validation ADE has stopped moving by then
  # (metrics.jsonl of the reproduce runs; docs/results.md). univ's training split is smaller
  # (109 steps per epoch), so min_steps gives it 28 epochs; the other scenes have >= 259 per epoch.
  epochs: 12
  min_steps: 3000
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
