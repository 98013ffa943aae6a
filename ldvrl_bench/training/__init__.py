"""Training: the loop shared by DQN and DDPG, checkpoints and resume, and the preset ablation."""
