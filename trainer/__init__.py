"""The online learner (the trainer issue)."""
