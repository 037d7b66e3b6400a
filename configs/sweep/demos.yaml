# A handful of demonstrations (MoDem's setting): per task and seed, 5 scripted-expert episodes and nothing else.
# Everything else is the defaults.
#   dcwm sweep --file configs/sweep/demos.yaml --arms ablation --out runs/sweep/demos
tasks: [mw/drawer-close-v3, mw/button-press-v3, mw/push-v3, mw/hammer-v3, mw/sweep-into-v3, mw/pick-place-v3,
        mw/coffee-pull-v3, mw/assembly-v3]
seeds: [0]
stages: [collect, pretrain, finetune, evaluate]
collect:
  seed_stride: 100000          # sweep seed s collects from seeds s·100000 + seed_offset on
  policy: scripted
  sources:
    - {seed_offset: 0, episodes: 5}
pretrain: {}
finetune:
  steps: 3000
  eval_every: 1500
  eval_episodes: 10
  checkpoint_every: 1500
evaluate:
  episodes: 20
