"""Plants: the translational model (2) and its disturbance models."""
