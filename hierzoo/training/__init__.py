"""Training's package side: what train/ppo.py and train/imitate.py share."""
