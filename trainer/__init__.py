"""The online learner (floor 3): the paper's Supervised Actor-Critic on torchrl, its
weights on the wire (safetensors), checkpoints, and the trainer service."""
