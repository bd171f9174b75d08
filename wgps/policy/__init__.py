"""The visuomotor policy: networks, vision pre-training."""
