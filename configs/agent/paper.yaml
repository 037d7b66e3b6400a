# The published DC-MPC settings (Scannell et al., ICLR 2025): ~10.5M parameters; ~2 s per update on 2 CPU cores.
latent_dim: 512
fsq_levels: [5, 3]
enc_dim: 256
mlp_dim: 512
num_q: 5
horizon: 5
rho: 0.9
gamma: 0.99
n_step: 3
tau: 0.005
batch_size: 512
lr_wm: 1.0e-4
lr_ac: 3.0e-4
grad_clip: 20.0
mppi_horizon: 3
iterations: 6
num_samples: 512
num_pi_trajs: 24
num_elites: 64
min_std: 0.05
max_std: 2.0
temperature: 0.5
