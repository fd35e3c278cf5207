"""Pieces of the Trainer kept out of `gelfusion/train.py` so its loop stays on one screen:
EMA of the weights, atomic checkpoints with RNG state, and the resumable, seeded data order."""
