# Cal-QL: Nakamoto, Zhai, Singh, Sodhani, Mark, Finn, Kumar, Levine, "Cal-QL: Calibrated Offline RL Pre-Training for
# Efficient Online Fine-Tuning", NeurIPS 2023 (arXiv 2303.05479). Run on d3rlpy 2.8.1 (CalQLConfig, fit,
# fit_online); values from d3rlpy's reproduction script, github.com/takuseno/d3rlpy:
# reproductions/finetuning/cal_ql_finetune.py (AntMaze, the only published d3rlpy recipe; not tuned for MetaWorld).
# Its reward scaler and sparse-reward transition picker are AntMaze's and are not used: MetaWorld rewards are dense.
# The published offline phase is 1,000,000 gradient steps, hours per run on a 2-core machine; dcwm's default is
# 3,000, which is still slow here at these sizes (4 × 256 critics, 10 action samples, max-Q backup): a weak-regime
# run (3,000 offline steps, then 3,000 online env steps) took 1,726 core-seconds (drawer-close, AMD EPYC), IQL's 134
# and the dcwm default's whole pipeline about 2,065. A sweep sets its own: finetune.overrides.offline_steps.
offline_steps: 3000
# cal_ql_finetune.py: MixedReplayBuffer, half of each batch from the dataset (the paper's 50/50 mix); the share is
# the finetune stage's offline_ratio (dcwm's default 0.5, the published one).
mixed_batches: true
actor_hidden_dims: [256, 256]            # d3rlpy's default encoder for the actor
critic_hidden_dims: [256, 256, 256, 256] # cal_ql_finetune.py: critic_encoder_factory 4 × 256
n_critics: 2                             # CQLConfig.n_critics
actor_learning_rate: 1.0e-4              # cal_ql_finetune.py
critic_learning_rate: 3.0e-4             # cal_ql_finetune.py
temp_learning_rate: 1.0e-4               # cal_ql_finetune.py
alpha_learning_rate: 3.0e-4              # cal_ql_finetune.py: α tuned by its Lagrangian
initial_temperature: 1.0                 # CQLConfig.initial_temperature
initial_alpha: 2.718281828               # cal_ql_finetune.py: math.e
alpha_threshold: 0.8                     # cal_ql_finetune.py
conservative_weight: 5.0                 # cal_ql_finetune.py (the paper's α = 5 on AntMaze)
n_action_samples: 10                     # CQLConfig.n_action_samples
max_q_backup: true                       # cal_ql_finetune.py
batch_size: 256                          # cal_ql_finetune.py
gamma: 0.99                              # CQLConfig.gamma
tau: 0.005                               # CQLConfig.tau
# cal_ql_finetune.py: 1,000 updates every 1,000 env steps (n_updates, update_interval), one per env step on
# average. dcwm runs them one per step (the finetune stage's updates_per_step, 1 by default: the published ratio).
published_updates_per_step: 1
