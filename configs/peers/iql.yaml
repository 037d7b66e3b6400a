# IQL: Kostrikov, Nair, Levine, "Offline Reinforcement Learning with Implicit Q-Learning", ICLR 2022
# (arXiv 2110.06169). Run on d3rlpy 2.8.1 (IQLConfig, fit, fit_online); values from d3rlpy's reproduction scripts,
# github.com/takuseno/d3rlpy: reproductions/offline/iql.py (D4RL locomotion: τ 0.7, β 3.0) and
# reproductions/finetuning/iql_finetune.py (the offline-to-online recipe: its steps, lr reset, FIFO buffer).
# The published offline phase is 1,000,000 gradient steps (iql_finetune.py; offline/iql.py: 500,000), which on a
# 2-core machine is hours per run; dcwm's default is 3,000 (about a minute with the tiny batch of a test, a few
# minutes at batch 256). A sweep sets its own: finetune.overrides.offline_steps.
offline_steps: 3000
# iql_finetune.py fills a FIFO buffer with the dataset's episodes and appends the online ones: one buffer, sampled
# uniformly (no fixed offline share), so the finetune stage's offline_ratio does not apply to IQL.
mixed_batches: false
actor_hidden_dims: [256, 256]    # d3rlpy's default VectorEncoderFactory; the paper: 2 × 256 for every network
critic_hidden_dims: [256, 256]   # each critic and the value function
n_critics: 2                     # IQLConfig.n_critics (the paper's clipped double Q)
actor_learning_rate: 3.0e-4      # both scripts
critic_learning_rate: 3.0e-4     # both scripts (the value function shares it)
actor_cosine_decay: true         # both scripts: CosineAnnealingLR over the offline steps; iql_finetune.py resets
                                 # the actor's rate to 3e-4 before fine-tuning
batch_size: 256                  # both scripts
gamma: 0.99                      # IQLConfig.gamma
tau: 0.005                       # IQLConfig.tau
# The paper's D4RL locomotion values (offline/iql.py), the nearest to MetaWorld's dense rewards; its AntMaze
# fine-tuning runs 0.9 and 10.0 (iql_finetune.py), its Kitchen/Adroit 0.7 and 0.5.
expectile: 0.7
weight_temp: 3.0
max_weight: 100.0                # both scripts
# iql_finetune.py: fit_online's defaults, one update per env step (update_interval 1, n_updates 1). dcwm's default
# finetune updates_per_step is also 1, so the iql arm runs the published ratio.
published_updates_per_step: 1
