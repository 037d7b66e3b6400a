# One world model for MetaWorld's MT10 (metaworld's own list): per task 50 scripted + 50 noisy-scripted (σ 0.3)
# episodes, one pretrain per seed over all ten tasks' datasets (each task an equal share of every batch), then per task
# a fine-tune of 3k online env steps from it and an evaluation of that task:
#   dcwm sweep --file configs/sweep/mt10.yaml --out runs/sweep/mt10
#   dcwm sweep --file configs/sweep/mt10.yaml --arms offline,default --out runs/sweep/mt10     # + the pretrained agent offline
# The single-task grid on the same data, seeds and budget is the same file without `multitask`:
#   dcwm sweep --file configs/sweep/mt10.yaml --set pretrain.multitask=false --out runs/sweep/mt10-single
# and the two side by side: dcwm sweep report runs/sweep/mt10 --against runs/sweep/mt10-single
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
finetune:                      # the expert regime's schedule (configs/sweep/expert.yaml as its runs were scored): the
  steps: 3000                  # single-task grid of this file with `--set pretrain.multitask=false` is the same jobs
  eval_every: 3000             # as those, so their seeds' runs can be reused
  eval_episodes: 20
  checkpoint_every: 1500
  eval_at_start: false         # the offline arm scores the start
evaluate:
  episodes: 20
