"""Training loops (offline pretraining, online fine-tuning), checkpoints and metric logs."""
