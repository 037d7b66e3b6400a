# A new task from a few of its episodes (MetaWorld's ML10, metaworld's own split). First one world model for the 10
# train tasks (per task 50 scripted + 50 noisy-scripted (σ 0.3) episodes, one pretrain over all of them):
#   dcwm sweep --file configs/sweep/mt10.yaml --tasks ml10-train --stages collect,pretrain --out runs/sweep/ml10-train
# then, per test task, 10 scripted episodes and 3k online env steps, three ways (this file):
#   (a) from the multi-task agent, the 10 episodes mixed into its fine-tune's batches (the new task's embedding row at
#   the mean of the learned ones; arm random-embedding: at a random unit row), (c) from scratch (recipe paper):
#   dcwm sweep --file configs/sweep/ml10.yaml --checkpoint runs/sweep/ml10-train/mw/multitask/0/pretrain --out runs/sweep/ml10
#   (b) a single-task agent pretrained on the same 10 episodes (the same collect seeds), fine-tuned:
#   dcwm sweep --file configs/sweep/ml10.yaml --stages collect,pretrain,finetune --arms default --out runs/sweep/ml10-single
# Fewer episodes of each new task: the same commands with --set collect.episodes=3 (and --out folders of their own).
tasks: [ml10-test]
seeds: [0]
stages: [collect, finetune]           # each arm's result: its fine-tune's last evaluation (20 episodes)
collect:
  seed_stride: 100000
  policy: scripted
  episodes: 10
pretrain: {}
finetune:
  steps: 3000
  eval_every: 3000
  eval_episodes: 20
  checkpoint_every: 3000
  eval_at_start: false
evaluate:
  episodes: 20
arms:
  default: null
  random-embedding: {finetune: {new_task_embedding: random}}
  scratch: null
