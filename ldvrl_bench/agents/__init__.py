"""The algorithms (DQN, DDPG, their networks and replay, the reference policies) and their registry."""
