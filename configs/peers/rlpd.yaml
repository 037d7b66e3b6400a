# SAC in RLPD's recipe: Ball, Smith, Kostrikov, Levine, "Efficient Online Reinforcement Learning with Offline
# Data", ICML 2023 (arXiv 2302.02948); values from its code, github.com/ikostrikov/rlpd @ c90fd4b:
# configs/td_config.py, configs/sac_config.py, configs/rlpd_config.py and the README's D4RL command.
# Run on Stable-Baselines3 2.9 (SAC); dcwm writes only the symmetric sampling buffer and the LayerNorm critic
# ensemble with its subset target (dcwm_pipeline/peers/sb3_parts.py).
hidden_dims: [256, 256]         # td_config.hidden_dims (the locomotion setting; Adroit/AntMaze use 3 × 256)
n_critics: 10                   # rlpd_config.num_qs
n_min_critics: 2                # rlpd_config.num_min_qs (REDQ's M)
critic_layer_norm: true         # rlpd_config.critic_layer_norm
learning_rate: 3.0e-4           # td_config actor_lr, critic_lr; sac_config temp_lr
batch_size: 256                 # train_finetuning.py --batch_size
gamma: 0.99                     # td_config.discount
tau: 0.005                      # td_config.tau
init_temperature: 1.0           # sac_config.init_temperature
target_entropy_per_action_dim: -0.5   # SACLearner: target_entropy = -action_dim / 2
# The README runs 5,000 random-action steps (--start_training 5000) of a 250k–1M step budget; dcwm's budgets are
# 3k–10k steps, which that would spend whole. 0: updates (on the offline half) from the first online step, as
# dcwm's fine-tuning does.
learning_starts: 0
# The README's --utd_ratio 20 for every state-based task. Stated here; a sweep runs it as the `rlpd-utd20` arm
# (finetune updates_per_step 20), while the `rlpd` arm runs dcwm's own ratio (finetune updates_per_step).
published_updates_per_step: 20
