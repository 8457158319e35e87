# BiTraP-NP as bitrap_np_bwd48.yaml (paper width except a 48-wide backward decoder GRU and input,
# twice-longer schedule) plus model.backward_context: the backward GRU's input at every step also
# gets a linear map of the forward decoder's 256-wide state at that step, computed once per agent,
# so the many-sample latency stays that of bitrap_np_bwd48. Not in the paper; an attempt to meet
# the foundation issue's accuracy (0.27 / 0.49 m) and latency (3 / 15 ms) targets with one model
# (docs/results.md, "A narrow backward decoder"). Seed 0 (AMD EPYC): five-scene honest average
# 0.263 / 0.483 m; one agent 2.1 / 12.1-12.8 ms with 20 / 2000 samples through torch.compile
# (benchmarks/backward_context.txt).
#   bitrap reproduce eth_ucy --model bitrap_np_bwd48_ctx --protocol honest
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
  backward_context: true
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
