# CPU preset: the paper's architecture and losses, narrower and with a lighter planner, so pretraining and
# planning are practical on 2 CPU cores (see benchmarks/planning_speed.py and benchmarks/pretrain_learning.py).
latent_dim: 64
fsq_levels: [5, 3]
enc_dim: 256
mlp_dim: 256
num_q: 5
horizon: 5
rho: 0.9
gamma: 0.99
n_step: 3
tau: 0.005
batch_size: 256
lr_wm: 3.0e-4
lr_ac: 3.0e-4
grad_clip: 20.0
mppi_horizon: 3
iterations: 4
num_samples: 256
num_pi_trajs: 24
num_elites: 32
min_std: 0.05
max_std: 2.0
temperature: 0.5
