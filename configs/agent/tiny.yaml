# Smoke-test preset: every component at toy width, for tests and quick pipeline checks. It learns little.
latent_dim: 8
fsq_levels: [5, 3]
enc_dim: 32
mlp_dim: 32
batch_size: 32
lr_wm: 1.0e-3
lr_ac: 1.0e-3
mppi_horizon: 3
iterations: 2
num_samples: 32
num_pi_trajs: 4
num_elites: 8
