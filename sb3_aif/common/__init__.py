"""Pieces both SB3 algorithms share: checking what the env returns, and fitting the models from the buffer."""
