# Expert-rich data: per task and seed, 50 scripted-expert episodes and 50 noisy ones (Gaussian σ 0.3: the expert
# still succeeds ≈ 100 %). Everything else is the defaults. The same grid as offline-to-online.yaml, scored on 20
# evaluation episodes and with fine-tuning evaluations at 1,500 and 3,000 online env steps.
#   dcwm sweep --file configs/sweep/expert.yaml --arms ablation --out runs/sweep/expert
tasks: [mw/drawer-close-v3, mw/button-press-v3, mw/push-v3, mw/hammer-v3, mw/sweep-into-v3, mw/pick-place-v3,
        mw/coffee-pull-v3, mw/assembly-v3]
seeds: [0]
stages: [collect, pretrain, finetune, evaluate]
collect:
  seed_stride: 100000          # sweep seed s collects from seeds s·100000 + seed_offset on
  policy: scripted
  episodes: 50
  sources:
    - {seed_offset: 0}
    - {seed_offset: 1000, noise: 0.3}
pretrain: {}
finetune:
  steps: 3000
  eval_every: 1500
  eval_episodes: 10
  checkpoint_every: 1500
evaluate:
  episodes: 20
