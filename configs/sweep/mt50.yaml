# All 50 MetaWorld v3 tasks (MT50) from weak logs: per task and seed the weak regime's collection (10 scripted-expert
# episodes and 90 of the expert at σ 1.0 with a random action 30 % of the time, as configs/sweep/weak.yaml), one
# pretrain per seed over all fifty tasks' datasets (one agent, a learned task embedding, each task an equal share of
# every batch), then per task a fine-tune of 3,000 online env steps from it and an evaluation of that task:
#   dcwm sweep --file configs/sweep/mt50.yaml --out runs/sweep/mt50
#   dcwm sweep --file configs/sweep/mt50.yaml --arms bc,default --out runs/sweep/mt50     # + behaviour cloning, the expert
# One model per task on the same data, seeds and budget is the same file without `multitask`:
#   dcwm sweep --file configs/sweep/mt50.yaml --set pretrain.multitask=false --out runs/sweep/mt50-single
# and the two side by side: dcwm sweep report runs/sweep/mt50 --against runs/sweep/mt50-single. The report's
# tasks.png draws the fifty a row each, furthest below the scripted expert first.
tasks: [mt50]
seeds: [0]
stages: [collect, pretrain, finetune, evaluate]
collect:
  seed_stride: 100000          # sweep seed s collects from seeds s·100000 + seed_offset on
  policy: scripted
  sources:
    - {seed_offset: 0, episodes: 10}
    - {seed_offset: 1000, episodes: 90, noise: 1.0, epsilon: 0.3}
pretrain:
  multitask: true              # one agent for all tasks: <out>/mw/multitask/<seed>/pretrain/
finetune:
  steps: 3000
  eval_every: 3000
  eval_episodes: 20
  checkpoint_every: 1500
  eval_at_start: false         # the bc arm scores the start
evaluate:
  episodes: 20
