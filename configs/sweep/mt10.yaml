# One world model for MetaWorld's MT10 (metaworld's own list): per task 50 scripted + 50 noisy-scripted (σ 0.3)
# episodes, one pretrain per seed over all ten tasks' datasets (each task an equal share of every batch), then per task
# a fine-tune of 3k online env steps from it and an evaluation of that task:
#   dcwm sweep --file configs/sweep/mt10.yaml --out runs/sweep/mt10
#   dcwm sweep --file configs/sweep/mt10.yaml --arms offline,default --out runs/sweep/mt10     # + the pretrained agent offline
# The single-task grid on the same data, seeds and budget is the same file without `multitask`:
#   dcwm sweep --file configs/sweep/mt10.yaml --set pretrain.multitask=false --out runs/sweep/mt10-single
tasks: [mt10]
seeds: [0]
stages: [collect, pretrain, finetune, evaluate]
collect:
  seed_stride: 100000
  policy: scripted
  episodes: 50
  sources:
    - {seed_offset: 0}
    - {seed_offset: 1000, noise: 0.3}
pretrain:
  multitask: true              # one agent for all tasks: <out>/mw/multitask/<seed>/pretrain/
finetune:
  steps: 3000
  eval_every: 3000
  eval_episodes: 10
  checkpoint_every: 3000
evaluate:
  episodes: 10
