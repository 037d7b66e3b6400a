# The many-task offline-to-online benchmark as a sweep (benchmarks/offline_to_online.py runs it with arms offline,default):
#   dcwm sweep --file configs/sweep/offline-to-online.yaml --out runs/sweep/o2o            # ≈ 15 core-minutes a job at 3k steps
#   dcwm sweep --file configs/sweep/offline-to-online.yaml --seeds 0,1,2 --set finetune.steps=10000 --out runs/sweep/o2o-10k
# Per task and seed: 50 scripted + 50 noisy-scripted (σ 0.3) episodes, pretrain with the defaults (recipe
# offline-to-online, preset small), fine-tune with the defaults for `finetune.steps` online env steps, evaluate.
tasks: [mw/drawer-close-v3, mw/button-press-v3, mw/push-v3, mw/hammer-v3, mw/sweep-into-v3, mw/pick-place-v3,
        mw/coffee-pull-v3, mw/assembly-v3]
seeds: [0]
stages: [collect, pretrain, finetune, evaluate]
collect:
  seed_stride: 100000          # sweep seed s collects from seeds s·100000 + seed_offset on, as the benchmark does
  policy: scripted
  episodes: 50
  sources:
    - {seed_offset: 0}
    - {seed_offset: 1000, noise: 0.3}
pretrain: {}                   # the defaults: steps by data size (100 episodes → 1,406 updates)
finetune:
  steps: 3000                  # online env steps (the README's measured budget; the issue's bar is 10000)
  eval_every: 3000
  eval_episodes: 10
  checkpoint_every: 3000
evaluate:
  episodes: 10                 # seeds 10,000,000 + k, never a data seed; with the prior policy and the scripted expert
